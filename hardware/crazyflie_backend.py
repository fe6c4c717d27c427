"""The `crazyflie` backend: agents.backend.Backend for a robot that is a real (or simulated)
Crazyflie flown by a gateway. The robot process is the same as in simulation; only this
object changes.

- `pose()` is the drone's `stateEstimate` x/y as the gateway reports it. After `apply()` it
  waits until the gateway says the command's period has been flown (`cmd_done`), so the
  pose the agent reports, and plans from next, is where the drone ended up, as `SimRobot`
  returns x⁺ after `apply`.
- `measurements()` synthesises range/bearing from the target positions exactly as `SimRobot`
  does (tracking.sensor.measure, noise from `default_rng([seed, 3, robot_id])`), from the
  drone's measured position, so metrics stay comparable with the simulator. The targets are
  the world's truth the agent passes in, unless a motion-capture feed publishes
  `hw/targets` (then the freshest feed wins).
- A keep-alive thread sends `hold` while the agent's loop is alive (or still starting), so
  the gateway's watchdog fires when the robot process dies or hangs, not when a lockstep
  step is merely slow.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time

import numpy as np
import zenoh

from tracking.ekf import Reading
from tracking.scenario import Scenario
from tracking.sensor import measure
from transport import keys
from transport.config import SessionSettings

from . import messages as hm
from .channel import HwChannel

log = logging.getLogger("rtt.hw.backend")

SENSOR_STREAM = 3  # as sim_backend.physics: one noise stream per robot
KEEPALIVE_S = 0.2
LOOP_SILENCE_S = 10.0  # the loop not touching the backend this long: stop the keep-alive
DONE_GRACE_S = 2.0  # beyond the command's period, waiting for the gateway to confirm it
FEED_FRESH_S = 0.5


class DroneUnavailable(RuntimeError):
    pass


class CrazyflieBackend:
    def __init__(self, scenario: Scenario, robot_id: int, seed: int, settings: SessionSettings,
                 run: str, start_timeout: float = 60.0, take_off: bool = True):
        self.sc = scenario
        self.id = robot_id
        spec = scenario.robots[robot_id]
        self.u_max = spec.u_max
        self._assigned = [j for j, a in enumerate(scenario.assignment[robot_id]) if a]
        self._rng = np.random.default_rng([seed, SENSOR_STREAM, robot_id])
        self.run = run
        # Its own session, dialling the same peers as the agent's, listening on nothing.
        self.ch = HwChannel(dataclasses.replace(settings, listen=[]), run,
                            keys.robot_sender(robot_id), congestion=zenoh.CongestionControl.BLOCK
                            ).open()
        self._cond = threading.Condition()
        self._state: hm.DroneState | None = None
        self._feed: tuple[float, np.ndarray] | None = None
        self._x = np.array(spec.start, float)
        self._pending: int | None = None
        self._pending_deadline = 0.0
        self._touched = time.monotonic()
        self._started = False
        self._closed = threading.Event()
        self._cmd_key = hm.cmd_key(run, robot_id)
        try:
            self.ch.subscribe(hm.state_key(run, robot_id), tag="state")
            self.ch.subscribe(hm.targets_key(run), tag="targets")
            self._reader = threading.Thread(target=self._read, daemon=True,
                                            name=f"cf-backend-{robot_id}")
            self._reader.start()
            self._keepalive = threading.Thread(target=self._keep_alive, daemon=True,
                                               name=f"cf-keepalive-{robot_id}")
            # Before the take-off: its commands feed the gateway's watchdog, and a take-off
            # longer than the watchdog's hover time must not end in a hover.
            self._keepalive.start()
            if take_off:
                self._take_off(start_timeout)
        except BaseException:
            self.close(land=False)
            raise

    # ------------------------------------------------------------------ Backend
    def pose(self) -> np.ndarray:
        self._touched = time.monotonic()
        if self._pending is not None:
            seq = self._pending
            with self._cond:
                ok = self._cond.wait_for(
                    lambda: self._state is not None and self._state.cmd_done >= seq,
                    max(0.0, self._pending_deadline - time.monotonic()))
            if not ok:
                log.warning("robot %d: the gateway did not confirm command %d in time",
                            self.id, seq)
            self._pending = None
        with self._cond:
            if self._state is not None:
                self._x = np.array(self._state.position[:2], float)
        return self._x.copy()

    def measurements(self, targets: np.ndarray, sensing_ok: bool,
                     extra: tuple[int, ...] = ()) -> list[Reading]:
        self._touched = time.monotonic()
        if not sensing_ok:
            return []
        with self._cond:
            feed = self._feed
        if feed is not None and time.monotonic() - feed[0] < FEED_FRESH_S:
            targets = feed[1]
        pos = (float(self._x[0]), float(self._x[1]))
        out = []
        for j in sorted(set(self._assigned).union(extra)):
            if j >= len(targets):
                continue
            z = measure(self._x, np.asarray(targets[j], float), self.sc.sensor, self._rng)
            out.append(Reading(self.id, j, pos, (float(z[0]), float(z[1]))))
        return out

    def apply(self, command: np.ndarray) -> None:
        self._touched = time.monotonic()
        self._started = True
        u = np.clip(np.nan_to_num(np.asarray(command, float)), -self.u_max, self.u_max)
        msg = hm.DroneCommand(self.id, "fly", [float(u[0]), float(u[1])], float(self.sc.dt))
        self.ch.publish(self._cmd_key, msg)
        self._pending = msg.seq
        self._pending_deadline = time.monotonic() + self.sc.dt + DONE_GRACE_S

    def close(self, land: bool = True) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        try:
            if land:
                for _ in range(3):  # cheap insurance against a lost sample
                    self.ch.publish(self._cmd_key, hm.DroneCommand(self.id, "land"))
        except Exception as exc:
            log.warning("robot %d: could not ask for a landing: %s", self.id, exc)
        finally:
            self.ch.close()

    # ------------------------------------------------------------------ internals
    @property
    def state(self) -> hm.DroneState | None:
        with self._cond:
            return self._state

    def _read(self) -> None:
        while not self._closed.is_set():
            try:
                item = self.ch.recv(0.2)
            except Exception:
                return
            if item is None:
                continue
            _, msg = item
            with self._cond:
                if isinstance(msg, hm.DroneState):
                    self._state = msg
                elif isinstance(msg, hm.TargetFeed):
                    self._feed = (time.monotonic(), np.array(msg.positions, float))
                self._cond.notify_all()

    def _keep_alive(self) -> None:
        while not self._closed.wait(KEEPALIVE_S):
            if self._started and time.monotonic() - self._touched > LOOP_SILENCE_S:
                continue  # the loop is stuck: let the gateway's watchdog land the drone
            try:
                self.ch.publish(self._cmd_key, hm.DroneCommand(self.id, "hold"))
            except Exception:
                return

    def _take_off(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        self.ch.wait_matching(self._cmd_key, timeout)
        last_ask = -1.0
        while time.monotonic() < deadline:
            st = self.state
            if st is not None and st.flight in ("flying", "hover"):
                return  # hover: airborne, holding (the latest state may already say so)
            if st is not None and st.flight in ("failed", "lost", "estop"):
                raise DroneUnavailable(f"robot {self.id}: drone is {st.flight}: {st.reason}")
            if st is not None and st.reason.startswith("take-off refused"):
                raise DroneUnavailable(f"robot {self.id}: {st.reason}")
            now = time.monotonic()
            if now - last_ask >= 0.5 and (st is None or st.flight in ("idle", "landed",
                                                                        "connecting")):
                self.ch.publish(self._cmd_key, hm.DroneCommand(self.id, "takeoff"))
                last_ask = now
            with self._cond:
                self._cond.wait(0.1)
        raise DroneUnavailable(f"robot {self.id}: not flying after {timeout:.0f} s "
                               f"(state: {self.state.flight if self.state else 'none heard'})")
