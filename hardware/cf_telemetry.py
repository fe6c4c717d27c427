"""What the simulated Crazyflie's log variables read (hardware.crazyflie_sim): the ones it
has physics for are live, in the firmware's units (positions m, velocities m/s, angles
degrees, pm.vbat volts, supervisor.info the supervisor's bitfield); every other variable of
the firmware's TOC reads 0.

kalman.* follow the Kalman estimator only while stabilizer.estimator selects it (2), as the
firmware's filter only runs then; kalman.statePX/PY/PZ are body-frame velocities, as the
firmware's state is.
"""

from __future__ import annotations

import math


def _body(sim, axis: int) -> float:
    c, s = math.cos(sim.yaw), math.sin(sim.yaw)
    return float((c * sim.v[0] + s * sim.v[1], -s * sim.v[0] + c * sim.v[1], sim.v[2])[axis])


def _pos(axis):  # the estimate: what external positioning corrects and dead reckoning drifts
    return lambda sim: float(sim.estimate()[axis])


def _vel(axis):
    return lambda sim: float(sim.v[axis])


def _yaw_deg(sim) -> float:
    return math.degrees(sim.yaw)


LIVE = {
    **{f"stateEstimate.{a}": _pos(i) for i, a in enumerate("xyz")},
    **{f"stateEstimate.v{a}": _vel(i) for i, a in enumerate("xyz")},
    "stateEstimate.yaw": _yaw_deg,
    "stateEstimate.qw": lambda sim: math.cos(sim.yaw / 2),
    "stateEstimate.qz": lambda sim: math.sin(sim.yaw / 2),
    **{f"kalman.state{a}": _pos(i) for i, a in enumerate("XYZ")},
    **{f"kalman.stateP{a}": (lambda i: lambda sim: _body(sim, i))(i) for i, a in enumerate("XYZ")},
    **{f"kalman.var{v}": (lambda sim: 1e-4 + sim.kalman_var)
       for v in ("X", "Y", "Z", "PX", "PY", "PZ", "D0", "D1", "D2")},
    "kalman.q0": lambda sim: math.cos(sim.yaw / 2),
    "kalman.q3": lambda sim: math.sin(sim.yaw / 2),
    "stabilizer.yaw": _yaw_deg,
    "stabilizer.thrust": lambda sim: 36000.0 if sim.motors else 0.0,
    "gyro.z": lambda sim: math.degrees(sim.yaw_rate),
    "acc.z": lambda sim: 1.0,  # in g: level, unaccelerated
    "pm.vbat": lambda sim: sim.battery(),
    "pm.vbatMV": lambda sim: sim.battery() * 1000,
    "pm.state": lambda sim: 3 if sim.battery() < 3.1 else 0,  # 3: low power
    "pm.batteryLevel": lambda sim: max(0.0, min(100.0, (sim.battery() - 3.0) / 1.2 * 100)),
    "supervisor.info": lambda sim: sim.supervisor_bits(),
    "sys.canfly": lambda sim: int(not sim.locked),
    "sys.isFlying": lambda sim: int(sim.motors),
    "range.zrange": lambda sim: sim.p[2] * 1000 if "bcFlow2" in sim.decks else 0.0,  # mm
}


def log_value(sim, entry) -> float:
    read = LIVE.get(entry.full)
    if read is None:
        return 0.0
    if entry.group == "kalman" and sim.params.get("stabilizer.estimator") != 2:
        return 0.0
    return read(sim)
