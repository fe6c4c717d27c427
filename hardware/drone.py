"""One drone as the gateway flies it: its flight state machine and every packet it is sent.

Runs on the gateway's one control thread (never on a cflib or zenoh callback). The drone
is driven through cflib's `Crazyflie` API only, so tests substitute a mock for the link.

    connecting → idle ─takeoff→ takeoff ─(at altitude)→ flying ⇄ hover
                                                          └──────→ landing → landed
    any state with a link ─e-stop→ estop        link error → lost        no link → failed

Take-off and landing are flown by the high-level commander (smooth onboard trajectories);
flight in between by streamed low-level position setpoints, which pre-empt the high-level
commander, so landing first sends notify-setpoint-stop to hand control back.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from . import messages as hm
from .safety import HOVER, LAND, BatteryMonitor, Geofence, Reference, Watchdog, clamp_velocity

log = logging.getLogger("rtt.hw.drone")

AIRBORNE = ("takeoff", "flying", "hover", "landing")


@dataclass
class MocapRule:
    """What the gateway does when a flying drone's body leaves the mocap frames: the
    firmware has no timeout on external position (its estimate dead-reckons on the IMU and
    drifts), so the gateway holds the drone after `hold_s` and lands it after `land_s`."""
    hold_s: float = 0.2
    land_s: float = 0.5
    pose: bool = False  # send extpose (with orientation) rather than extpos


@dataclass
class Limits:
    u_max: float = 1.0  # per component, the scenario's
    max_speed: float | None = 1.5  # norm cap, m/s
    max_duration: float = 1.0  # longest period one command may fly, s


@dataclass
class Timing:
    rate_hz: float = 20.0  # low-level setpoint stream
    takeoff_s: float = 2.0
    takeoff_grace_s: float = 2.0  # not at altitude this long after: abort and land
    land_speed: float = 0.3  # m/s
    land_min_s: float = 1.0
    settle_tol: float = 0.015  # m: a command's period is flown once the drone is this close
    settle_max_s: float = 0.3  # … or this long after its ramp ended
    estop_repeat_s: float = 0.5  # stop packets repeated this long (radio packets get lost)
    max_send_errors: int = 5  # consecutive failed sends that mean the link is gone
    start_tol: float | None = 0.3  # take-off refused farther than this from its start, m


class Drone:
    def __init__(self, robot: int, uri: str, altitude: float, fence: Geofence, limits: Limits,
                 timing: Timing, battery: BatteryMonitor, watchdog: Watchdog,
                 start_xy=None):
        self.robot = robot
        self.uri = uri
        self.altitude = float(altitude)
        self.fence = fence
        self.limits = limits
        self.timing = timing
        self.battery = battery
        self.watchdog = watchdog
        self.start_xy = None if start_xy is None else np.asarray(start_xy, float)
        self.cf = None
        self.flight = "connecting"
        self.reason = ""
        self.pos: np.ndarray | None = None
        self.ref: Reference | None = None
        self.cmd_done = -1
        self._pending: int | None = None
        self._last_sent = -math.inf  # time of the last low-level setpoint
        self._final_sent = False  # the setpoint at the ramp's end has gone out
        self._phase_end = 0.0  # end of the take-off or landing trajectory
        self._estop_until = -math.inf
        self._errors = 0
        self.dirty = True  # state changed: publish now
        self.setpoint = np.zeros(3)
        self.clamped = 0
        # Motion capture (hardware.mocap), when this drone has a body: its last frame,
        # the dropout under way and every dropout seen (for the run's report).
        self.mocap: MocapRule | None = None
        self.mocap_body = ""
        self.mocap_t: float | None = None
        self.dropout: dict | None = None
        self.dropouts: list[dict] = []
        self.extpos_sent = 0
        self.history: list[tuple[float, str, str]] = []  # (time, flight, reason)

    # ------------------------------------------------------------------ events
    def attach(self, cf, now: float) -> None:
        self.cf = cf
        self._set("estop" if self.flight == "estop" else "idle", self.reason)
        if self.flight == "estop":
            self._estop_until = now + self.timing.estop_repeat_s

    def failed(self, why: str) -> None:
        self._set("failed", why)

    def lost(self, now: float, why: str) -> None:
        if self.flight in ("failed", "lost"):
            return
        log.error("robot %d: link lost (%s) while %s", self.robot, why, self.flight)
        self.cf = None
        self._set("lost", why)
        self._complete_pending()

    def on_log(self, now: float, data: dict) -> None:
        try:
            p = np.array([float(data["stateEstimate.x"]), float(data["stateEstimate.y"]),
                          float(data["stateEstimate.z"])])
            vbat = float(data["pm.vbat"])
        except (KeyError, TypeError, ValueError):
            return
        if not (np.all(np.isfinite(p)) and math.isfinite(vbat)):
            return
        self.pos = p
        self.battery.update(now, vbat)
        self._check_done(now)

    def on_mocap(self, now: float, pos, quat) -> None:
        """A frame with this drone's body: forward it as external position."""
        self.mocap_t = now
        if self.dropout is not None:
            d, self.dropout = self.dropout, None
            d["duration_s"] = round(now - d["t0"], 3)
            log.warning("robot %d: motion capture back after %.2f s", self.robot,
                        d["duration_s"])
            self.dirty = True
        if self.cf is None or self.flight in ("estop", "failed", "lost"):
            return
        x, y, z = map(float, pos)
        if self.mocap.pose:
            sent = self._send(lambda: self.cf.extpos.send_extpose(x, y, z, *map(float, quat)))
        else:
            sent = self._send(lambda: self.cf.extpos.send_extpos(x, y, z))
        self.extpos_sent += sent

    def mocap_holding(self) -> bool:
        return self.dropout is not None

    def _mocap_check(self, now: float) -> bool:
        """In flight without frames: hold, then land. True if it landed the drone."""
        if self.mocap is None:
            return False
        age = math.inf if self.mocap_t is None else now - self.mocap_t
        if age >= self.mocap.hold_s - 1e-4 and self.dropout is None:
            t0 = now if self.mocap_t is None else self.mocap_t
            self.dropout = {"t0": t0, "during": self.flight, "action": "hold",
                            "duration_s": None}
            self.dropouts.append(self.dropout)
            log.warning("robot %d: no motion capture for %.2f s while %s: holding",
                        self.robot, age, self.flight)
            if self.flight in ("flying", "hover") and self.ref is not None:
                self.ref.hold(now)
                self._complete_pending()
                self._set("hover", "mocap lost")
        if age >= self.mocap.land_s - 1e-4 and self.flight in ("takeoff", "flying", "hover"):
            self.dropout["action"] = "land"
            self._land(now, f"mocap lost for {self.mocap.land_s:.2f} s")
            return True
        return False

    def on_command(self, now: float, cmd: hm.DroneCommand) -> None:
        self.watchdog.feed(now)
        if self.mocap_holding() and cmd.mode in ("fly", "hold"):
            # Holding for want of a position: nothing is flown; a fly is done at once, so
            # the robot plans on from where the drone holds.
            if cmd.mode == "fly":
                self.cmd_done = max(self.cmd_done, cmd.seq)
                self.dirty = True
            return
        if cmd.mode == "takeoff":
            self._takeoff(now)
        elif cmd.mode == "land":
            if self.flight in ("takeoff", "flying", "hover"):
                self._land(now, "requested")
        elif cmd.mode == "fly":
            if self.flight in ("flying", "hover") and self.ref is not None:
                if self.flight == "hover":
                    self._set("flying", "")
                v, _ = clamp_velocity(cmd.velocity, self.limits.u_max, self.limits.max_speed)
                duration = min(max(0.0, cmd.duration), self.limits.max_duration)
                before = self.ref.clamped
                self.ref.command(now, v, duration)
                self.clamped += self.ref.clamped - before
                self._complete_pending()
                self._pending = cmd.seq
                self._final_sent = False
            else:
                # Not flying: nothing to fly; say so at once so the robot never waits on it.
                self.cmd_done = max(self.cmd_done, cmd.seq)
                self.dirty = True
        elif cmd.mode == "hold" and self.flight == "hover":
            self._set("flying", "")

    def estop(self, now: float, why: str) -> None:
        self._complete_pending()
        self._set("estop", why or "e-stop")
        self._estop_until = now + self.timing.estop_repeat_s
        self._send_estop()

    # ------------------------------------------------------------------ the control tick
    def next_wake(self, now: float) -> float:
        period = 1.0 / self.timing.rate_hz
        wake = math.inf
        if self.flight in ("flying", "hover"):
            wake = self._last_sent + period
            if self._pending is not None and not self._final_sent and self.ref is not None:
                wake = min(wake, self.ref.end_time)
        elif self.flight in ("takeoff", "landing"):
            wake = self._phase_end
        elif self.flight == "estop" and now < self._estop_until:
            wake = now + period
        if self.mocap is not None and self.flight in ("takeoff", "flying", "hover"):
            seen = self.mocap_t if self.mocap_t is not None else now
            for due in (seen + self.mocap.hold_s, seen + self.mocap.land_s):
                if due > now:
                    wake = min(wake, due)
                    break
        return wake

    def tick(self, now: float) -> None:
        f = self.flight
        if f == "estop":
            if now < self._estop_until:
                self._send_estop()
            return
        if self.cf is None:
            return
        if f in ("takeoff", "flying", "hover") and self.battery.low(now):
            self._land(now, f"battery low ({self.battery.vbat:.2f} V)")
            return
        if f in ("takeoff", "flying", "hover") and self._mocap_check(now):
            return
        f = self.flight
        if f == "takeoff":
            if now >= self._phase_end:
                z = self.pos[2] if self.pos is not None else 0.0
                if z >= 0.8 * self.altitude:
                    xy = self.pos[:2] if self.pos is not None else self.start_xy
                    self.ref = Reference(self.fence, xy)
                    self._set("flying", "")
                    self._stream(now)
                elif now >= self._phase_end + self.timing.takeoff_grace_s:
                    self._land(now, f"take-off failed: at {z:.2f} m, not {self.altitude:.2f} m")
            return
        if f in ("flying", "hover"):
            verdict = self.watchdog.verdict(now)
            if verdict == LAND:
                self._land(now, f"no command for {self.watchdog.land_s:.1f} s")
                return
            if verdict == HOVER and f == "flying" and not self.mocap_holding():
                self.ref.hold(now)
                self._complete_pending()
                self._set("hover", f"no command for {self.watchdog.hover_s:.1f} s")
            if now >= self._last_sent + 1.0 / self.timing.rate_hz - 1e-4 or (
                    self._pending is not None and not self._final_sent
                    and now >= self.ref.end_time):
                self._stream(now)
            return
        if f == "landing" and now >= self._phase_end:
            self._send(lambda: self.cf.high_level_commander.stop())
            self._set("landed", self.reason)

    # ------------------------------------------------------------------ internals
    def _set(self, flight: str, reason: str) -> None:
        if flight != self.flight or reason != self.reason:
            if flight != self.flight:
                log.info("robot %d: %s → %s %s", self.robot, self.flight, flight, reason)
                self.history.append((time.monotonic(), flight, reason))
            self.flight, self.reason = flight, reason
            self.dirty = True

    def _complete_pending(self) -> None:
        if self._pending is not None:
            self.cmd_done = max(self.cmd_done, self._pending)
            self._pending = None
            self.dirty = True

    def _check_done(self, now: float) -> None:
        if self._pending is None or self.ref is None or not self._final_sent:
            return
        if now < self.ref.end_time:
            return
        close = self.pos is not None and float(np.hypot(*(self.pos[:2] - self.ref.goal))) \
            <= self.timing.settle_tol
        if close or now >= self.ref.end_time + self.timing.settle_max_s:
            self._complete_pending()

    def _stream(self, now: float) -> None:
        gap = now - self._last_sent
        if self.flight in ("flying", "hover") and 0.15 < gap < 10:
            log.warning("robot %d: %.0f ms since the last setpoint", self.robot, gap * 1e3)
        xy = self.ref.at(now)
        self.setpoint = np.array([xy[0], xy[1], self.altitude])
        if self._send(lambda: self.cf.commander.send_position_setpoint(
                float(xy[0]), float(xy[1]), self.altitude, 0.0)):
            self._last_sent = now
            if now >= self.ref.end_time:
                self._final_sent = True
                self._check_done(now)

    def _takeoff(self, now: float) -> None:
        if self.flight not in ("idle", "landed"):
            if self.flight in AIRBORNE or self.flight == "connecting":
                return  # already up, or not yet connected: the robot asks again
            self.reason = f"take-off refused: drone is {self.flight}"
            self.dirty = True
            return
        if self.pos is None or math.isnan(self.battery.vbat):
            return  # no telemetry yet; the robot repeats its request
        ok, why = self.battery.can_take_off()
        if ok and self.mocap is not None and (
                self.mocap_t is None or now - self.mocap_t > self.mocap.hold_s):
            ok, why = False, f"no motion capture of its body {self.mocap_body!r}"
        if ok and self.dropout is not None:  # a dropout seen on the ground is over
            self.dropout = None
        if ok and not self.fence.contains_xy(self.pos):
            ok, why = False, f"outside the geofence at {self.pos[:2].round(2).tolist()}"
        if ok and self.start_xy is not None and self.timing.start_tol is not None:
            off = float(np.hypot(*(self.pos[:2] - self.start_xy)))
            if off > self.timing.start_tol:
                ok, why = False, (f"{off:.2f} m from its start {self.start_xy.tolist()} "
                                  f"(> {self.timing.start_tol} m)")
        if not ok:
            log.warning("robot %d: take-off refused: %s", self.robot, why)
            self._set(self.flight, f"take-off refused: {why}")
            return
        self._send(lambda: self.cf.supervisor.send_arming_request(True))
        self._send(lambda: self.cf.high_level_commander.takeoff(
            self.altitude, self.timing.takeoff_s))
        self._phase_end = now + self.timing.takeoff_s
        self._last_sent = -math.inf  # a new stint of the stream
        self.setpoint = np.array([self.pos[0], self.pos[1], self.altitude])
        self._set("takeoff", "")

    def _land(self, now: float, why: str) -> None:
        self._complete_pending()
        z = self.pos[2] if self.pos is not None else self.altitude
        duration = max(self.timing.land_min_s, z / self.timing.land_speed)
        self._send(lambda: self.cf.commander.send_notify_setpoint_stop())
        self._send(lambda: self.cf.high_level_commander.land(0.0, duration))
        self._phase_end = now + duration + 0.2
        self._set("landing", why)

    def _send_estop(self) -> None:
        if self.cf is None:
            return
        self._send(lambda: self.cf.supervisor.send_emergency_stop(), count=False)
        self._send(lambda: self.cf.commander.send_stop_setpoint(), count=False)

    def _send(self, fn, count: bool = True) -> bool:
        try:
            fn()
            self._errors = 0
            return True
        except Exception as exc:  # a radio error must not take down the other drones
            if count:
                self._errors += 1
            log.warning("robot %d: send failed (%d in a row): %s", self.robot, self._errors, exc)
            if self._errors >= self.timing.max_send_errors:
                self.lost(0.0, f"{self._errors} sends failed: {exc}")
            return False


    def report(self, t0: float) -> dict:
        """What the run reports about this drone (the gateway's report file)."""
        return {"uri": self.uri, "flight": self.flight, "reason": self.reason,
                "clamped": self.clamped, "extpos_sent": self.extpos_sent,
                "history": [[round(t - t0, 3), f, r] for t, f, r in self.history],
                "mocap_dropouts": [{"at_s": round(d["t0"] - t0, 3), "during": d["during"],
                                    "action": d["action"], "duration_s": d["duration_s"]}
                                   for d in self.dropouts]}

    def state(self) -> hm.DroneState:
        pos = self.pos.tolist() if self.pos is not None else [0.0, 0.0, 0.0]
        vbat = self.battery.vbat if math.isfinite(self.battery.vbat) else 0.0
        return hm.DroneState(self.robot, self.flight, pos, vbat, self.cmd_done,
                             self.setpoint.tolist(), self.reason[:hm.TEXT])
