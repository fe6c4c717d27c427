"""Motion capture for a flight: positions of drones and targets, from Vicon, OptiTrack,
Qualisys or VRPN through the `motioncapture` package (Crazyswarm2's library), or from the
simulated drones' own motion-capture stream (hardware.sim_mocap) in a dry run.

The gateway sends each drone its body's position as external position (cflib's
`extpos.send_extpos`, or `send_extpose` with the body's orientation) once per mocap frame,
as Crazyswarm2 does: the firmware's Kalman fuses every measurement it gets, and a mocap
system runs at 100–300 Hz. Targets' positions go to the robots as a `TargetFeed`.

A source is any object with `next_frame(timeout) -> dict[name, Body] | None`; the reader
thread only waits on it and enqueues frames for the gateway's control thread.

The configuration (a YAML file, `rtt gateway --mocap FILE`):

```yaml
type: vicon          # motioncapture's: vicon, optitrack, qualisys, vrpn, nokov, mock
hostname: 192.168.1.5
options: {}          # other motioncapture settings, e.g. {interface_ip: 192.168.1.2}
drones: {0: cf0, 1: cf1}       # robot id → rigid body name
targets: [target0, target1]    # rigid body of each scenario target, in order (optional)
pose: false          # true: send extpose (position and orientation)
hold_after_s: 0.2    # no frame of a flying drone's body this long: it holds
land_after_s: 0.5    # … this long: it lands
```
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, field

log = logging.getLogger("rtt.hw.mocap")

KEYS = {"type", "hostname", "options", "drones", "targets", "pose", "hold_after_s",
        "land_after_s"}


class MocapConfigError(ValueError):
    pass


class MocapUnavailable(RuntimeError):
    """The motion-capture system could not be reached or opened."""


@dataclass(frozen=True)
class Body:
    position: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x y z w


@dataclass
class MocapConfig:
    type: str
    hostname: str = "localhost"
    options: dict = field(default_factory=dict)
    drones: dict[int, str] = field(default_factory=dict)
    targets: list[str] = field(default_factory=list)
    pose: bool = False
    hold_after_s: float = 0.2
    land_after_s: float = 0.5

    @classmethod
    def from_dict(cls, d) -> "MocapConfig":
        if not isinstance(d, dict):
            raise MocapConfigError("mocap: expected a mapping")
        unknown = set(d) - KEYS
        if unknown:
            raise MocapConfigError(f"mocap: unknown keys {sorted(unknown)} (known: "
                                   f"{sorted(KEYS)})")
        if not isinstance(d.get("type"), str):
            raise MocapConfigError("mocap: `type` is required (vicon, optitrack, qualisys, "
                                   "vrpn, mock, cfsim)")
        try:
            drones = {int(k): str(v) for k, v in (d.get("drones") or {}).items()}
            targets = [str(t) for t in (d.get("targets") or [])]
            hold, land = float(d.get("hold_after_s", 0.2)), float(d.get("land_after_s", 0.5))
        except (TypeError, ValueError, AttributeError) as exc:
            raise MocapConfigError(f"mocap: {exc}") from None
        names = list(drones.values()) + targets
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise MocapConfigError(f"mocap: body names used twice: {dup}")
        if not 0 < hold <= land:
            raise MocapConfigError("mocap: need 0 < hold_after_s <= land_after_s")
        return cls(d["type"], str(d.get("hostname", "localhost")),
                   {str(k): str(v) for k, v in (d.get("options") or {}).items()},
                   drones, targets, bool(d.get("pose", False)), hold, land)

    @classmethod
    def load(cls, path: str) -> "MocapConfig":
        import yaml

        from tracking.scenario_parse import yaml_problem

        with open(path) as f:
            try:
                data = yaml.safe_load(f)
            except yaml.YAMLError as exc:
                raise MocapConfigError(f"not valid YAML: {yaml_problem(exc)}") from None
        return cls.from_dict(data)

    def check_robots(self, robots) -> None:
        """Every drone body's robot must be one this gateway flies."""
        extra = sorted(set(self.drones) - set(robots))
        if extra:
            raise MocapConfigError(f"mocap: drones {extra} are not flown by this gateway "
                                   f"(its robots: {sorted(robots)})")


class MotionCaptureSource:
    """The `motioncapture` package: `connect(type, {hostname, …})`, then one
    `waitForNextFrame()` per frame (it releases the GIL while it waits)."""

    def __init__(self, cfg: MocapConfig):
        import motioncapture

        self._mc = motioncapture.connect(cfg.type, {"hostname": cfg.hostname, **cfg.options})

    def next_frame(self, timeout: float) -> dict[str, Body] | None:
        # No timeout in the library: a silent system blocks here, which the gateway
        # notices as frames that stop (and holds, then lands).
        self._mc.waitForNextFrame()
        out = {}
        for name, rb in self._mc.rigidBodies.items():
            p, q = rb.position, rb.rotation
            out[str(name)] = Body((float(p[0]), float(p[1]), float(p[2])),
                                  (float(q.x), float(q.y), float(q.z), float(q.w)))
        return out

    def close(self) -> None:
        self._mc = None


def open_source(cfg: MocapConfig):
    try:
        if cfg.type == "cfsim":
            from .sim_mocap import SimMocapSource

            return SimMocapSource(cfg.hostname)
        return MotionCaptureSource(cfg)
    except Exception as exc:  # the library raises RuntimeError; a bad address, OSError
        raise MocapUnavailable(f"mocap: cannot open {cfg.type} at {cfg.hostname}: "
                               f"{type(exc).__name__}: {exc}") from None


class MocapReader:
    """A thread that reads frames and enqueues ("mocap", arrival, frame) on `events`. A
    frame with a non-finite value for a body drops that body (counted): a body a system
    lost is sent as NaN by some of them."""

    def __init__(self, source, events: queue.Queue, stop: threading.Event):
        self.source, self.events, self.stop = source, events, stop
        self.frames = 0
        self.bad_bodies = 0
        self.errors = 0
        self.thread = threading.Thread(target=self._run, name="mocap", daemon=True)

    def start(self) -> "MocapReader":
        self.thread.start()
        return self

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                frame = self.source.next_frame(0.2)
            except Exception as exc:  # a system that hiccups: keep reading, say so once a second
                self.errors += 1
                if self.errors == 1 or self.errors % 100 == 0:
                    log.warning("mocap read failed (%d so far): %s", self.errors, exc)
                self.stop.wait(0.01)  # a failing source must not spin a core; stop wakes it
                continue
            if frame is None:
                continue
            good = {}
            for name, b in frame.items():
                if all(math.isfinite(v) for v in (*b.position, *b.quat)):
                    good[name] = b
                else:
                    self.bad_bodies += 1
            self.frames += 1
            self.events.put(("mocap", time.monotonic(), good))
