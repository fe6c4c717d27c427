"""`rtt gateway`: the one process that owns a Crazyradio and every drone on it.

A Crazyradio can be claimed by one OS process only, so one gateway per radio flies all its
drones; robot processes talk to it over Zenoh (hardware.messages). Threads:

- the control thread (`run`): the only one that touches drone state or sends packets. It
  sleeps on one event queue until the next event or the next setpoint is due;
- one connector thread per drone (`link.connect`, with a deadline and retries), which
  hands a connected Crazyflie to the control thread through the queue;
- cflib's link threads and zenoh's callback threads, which only enqueue;
- with `--mocap`, one motion-capture reader thread (hardware.mocap), which only enqueues
  frames: the control thread sends each drone its body's position as extpos, publishes
  the targets' as a TargetFeed, and holds, then lands, a drone whose body is missing.

Safety (hardware.safety) is applied here, to every setpoint: geofence, speed limit, agent
watchdog (hover, then land), low battery, and the e-stop from any `rtt estop`.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass, field

from transport.config import SessionSettings

from . import link as cflink
from . import messages as hm
from .channel import HwChannel
from .drone import AIRBORNE, Drone, Limits, MocapRule, Timing
from .mocap import MocapConfig, MocapReader, open_source
from .safety import BatteryMonitor, Geofence, Watchdog

log = logging.getLogger("rtt.hw.gateway")

STATUS_PERIOD_S = 0.5
TARGET_FEED_HZ = 20.0  # the robots need ≥ 10 Hz (hardware.crazyflie_backend FEED_FRESH_S)
SHUTDOWN_GRACE_S = 2.0  # beyond the longest landing


@dataclass
class DroneSpec:
    robot: int
    uri: str
    altitude: float
    start: tuple[float, float] | None = None


@dataclass
class GatewayConfig:
    run: str
    settings: SessionSettings
    radio: int
    drones: list[DroneSpec]
    fence: Geofence
    limits: Limits = field(default_factory=Limits)
    timing: Timing = field(default_factory=Timing)
    hover_after_s: float = 0.5
    land_after_s: float = 3.0
    vbat_land: float = 3.2
    vbat_takeoff: float = 3.7
    connect_timeout_s: float = 10.0
    toc_cache: str | None = None
    mocap: MocapConfig | None = None
    mocap_source: object = None  # a ready source (tests); else opened from `mocap`
    report: str | None = None  # write what happened to each drone here at exit (JSON)


class Gateway:
    def __init__(self, cfg: GatewayConfig, factory=None):
        self.cfg = cfg
        self.events: queue.Queue = queue.Queue()
        self.factory = factory or cflink.default_factory(cfg.toc_cache)
        self.stop_event = threading.Event()
        self.drones = {
            d.robot: Drone(d.robot, d.uri, d.altitude, cfg.fence, cfg.limits, cfg.timing,
                           BatteryMonitor(cfg.vbat_land, cfg.vbat_takeoff),
                           Watchdog(cfg.hover_after_s, cfg.land_after_s), d.start)
            for d in cfg.drones}
        self._connectors: list[threading.Thread] = []
        self.estopped_at: float | None = None
        self.t0 = time.monotonic()
        self.mocap_reader: MocapReader | None = None
        self._feed_next = 0.0
        self.unknown_bodies: set[str] = set()
        self._known_bodies = (set() if cfg.mocap is None
                              else set(cfg.mocap.drones.values()).union(cfg.mocap.targets))
        self.frames_skipped = 0  # older frames not sent: a newer one had arrived
        if cfg.mocap is not None:
            cfg.mocap.check_robots(self.drones)
            rule = MocapRule(cfg.mocap.hold_after_s, cfg.mocap.land_after_s, cfg.mocap.pose)
            for robot, body in cfg.mocap.drones.items():
                self.drones[robot].mocap = rule
                self.drones[robot].mocap_body = body

    # ------------------------------------------------------------------ lifecycle
    def stop(self) -> None:
        """Land what flies, then leave (safe to call from a signal handler)."""
        self.stop_event.set()
        self.events.put(("wake", None, None))

    def run(self) -> int:
        cfg = self.cfg
        if factory_needs_drivers(self.factory):
            cflink.init_drivers()
        if cfg.toc_cache:
            # cflib creates it without exist_ok: concurrent connectors would race.
            os.makedirs(cfg.toc_cache, exist_ok=True)
        with HwChannel(cfg.settings, cfg.run, f"gateway/{cfg.radio}",
                       alive=("gateway", cfg.radio)) as ch:
            self.ch = ch
            for robot in self.drones:
                ch.subscribe(hm.cmd_key(cfg.run, robot), self.events, "cmd")
            ch.subscribe(hm.ESTOP_ANY_RUN, self.events, "estop")
            source = None
            if cfg.mocap is not None:
                source = cfg.mocap_source or open_source(cfg.mocap)
                self.mocap_reader = MocapReader(source, self.events, self.stop_event).start()
            for d in self.drones.values():
                t = threading.Thread(target=self._connect, args=(d.robot, d.uri), daemon=True,
                                     name=f"connect-{d.robot}")
                t.start()
                self._connectors.append(t)
            try:
                self._loop()
                self._shutdown()
            finally:
                self.stop_event.set()
                # In parallel: a link's close can wait ~1 s on its receive thread.
                closers = [threading.Thread(target=cflink.close_quietly, args=(d.cf,),
                                            daemon=True) for d in self.drones.values()
                           if d.cf is not None]
                for t in closers:
                    t.start()
                for t in closers:
                    t.join(4.0)
                for d in self.drones.values():
                    d.cf = None
                for t in self._connectors:
                    t.join(0.1)
                if self.mocap_reader is not None:
                    self.mocap_reader.thread.join(0.5)
                if source is not None and cfg.mocap_source is None:
                    source.close()
                if cfg.report:
                    self.write_report(cfg.report)
        failed = [r for r, d in self.drones.items() if d.flight == "failed"]
        return 0 if len(failed) < len(self.drones) else 1

    def _connect(self, robot: int, uri: str) -> None:
        try:
            cf = cflink.connect(uri, robot, self.events, self.cfg.connect_timeout_s,
                                self.factory, self.stop_event)
        except cflink.ConnectFailed as exc:
            self.events.put(("failed", robot, str(exc)))
            return
        except Exception as exc:  # whatever a link driver raises, the other drones fly
            self.events.put(("failed", robot, f"{type(exc).__name__}: {exc}"))
            return
        self.events.put(("connected", robot, cf))

    # ------------------------------------------------------------------ the control loop
    def _loop(self, until=None) -> None:
        next_status = 0.0
        while True:
            now = time.monotonic()
            if until is None and self.stop_event.is_set():
                return
            if until is not None and until(now):
                return
            if now >= next_status:
                self._publish_status()
                next_status = now + STATUS_PERIOD_S
            wake = min([next_status] + [d.next_wake(now) for d in self.drones.values()])
            try:
                ev = self.events.get(timeout=max(0.0, wake - time.monotonic()))
            except queue.Empty:
                ev = None
            now = time.monotonic()
            frame = None
            while ev is not None:
                if ev[0] == "mocap":
                    # Frames that queued up while this thread was late: only the newest is
                    # sent. An older one reaching the Kalman now would be fused as a
                    # measurement of now, and a burst of them crowds the radio.
                    frame = ev if frame is None else self._coalesce(frame, ev)
                else:
                    self._handle(now, ev)
                try:
                    ev = self.events.get_nowait()
                except queue.Empty:
                    ev = None
            if frame is not None:
                self._on_frame(now, frame[2])
            for d in self.drones.values():
                if now >= d.next_wake(now) - 1e-4:
                    d.tick(now)
                if d.dirty or d.flight in ("flying", "hover") and d._last_sent == now:
                    self._publish_state(d)

    def _handle(self, now: float, ev) -> None:
        kind, a, b, *rest = ev
        if kind == "estop":
            # Any sample on an e-stop key stops everything, even one that fails to decode:
            # the intent is unambiguous and a stop is never the unsafe choice.
            msg = self._decode_quiet(a, b)
            why = f"e-stop: {msg.reason or msg.src}" if msg is not None else "e-stop"
            log.error("%s: stopping every drone", why)
            self.estopped_at = now
            for d in self.drones.values():
                d.estop(now, why)
            return
        if kind == "cmd":
            msg = self.ch.decode(a, b)
            if isinstance(msg, hm.DroneCommand) and msg.robot in self.drones:
                self.drones[msg.robot].on_command(now, msg)
            return
        drone = self.drones.get(a)
        if drone is None:
            return
        if kind == "log":
            if drone.cf is not None:
                drone.on_log(b, rest[0])
        elif kind == "connected":
            if self.stop_event.is_set():
                cflink.close_quietly(b)
                return
            log.info("robot %d: connected to %s", a, drone.uri)
            drone.attach(b, now)
        elif kind == "failed":
            log.error("robot %d: not connected: %s (the others fly)", a, b)
            drone.failed(b)
        elif kind == "lost":
            drone.lost(now, b)

    def _coalesce(self, older, newer):
        """The newer frame, with any body it lacks taken from the older one (a body one
        frame missed is still fresher there than nowhere)."""
        self.frames_skipped += 1
        return (newer[0], newer[1], {**older[2], **newer[2]})

    def _on_frame(self, now: float, frame: dict) -> None:
        m = self.cfg.mocap
        for robot, body in m.drones.items():
            b = frame.get(body)
            if b is not None:
                self.drones[robot].on_mocap(now, b.position, b.quat)
        for name in frame.keys() - self._known_bodies - self.unknown_bodies:
            self.unknown_bodies.add(name)  # other things in the room: said once, then ignored
            log.info("mocap body %r is neither a drone nor a target here: ignored", name)
        if m.targets and now >= self._feed_next:
            bodies = [frame.get(t) for t in m.targets]
            if all(b is not None for b in bodies):  # partial: the robots keep the last one
                self._feed_next = now + 1.0 / TARGET_FEED_HZ
                try:
                    self.ch.publish(hm.targets_key(self.cfg.run), hm.TargetFeed(
                        [[b.position[0], b.position[1]] for b in bodies]))
                except Exception as exc:
                    log.debug("target feed publish failed: %s", exc)

    def report(self) -> dict:
        r = self.mocap_reader
        return {"radio": self.cfg.radio,
                "drones": {str(k): d.report(self.t0) for k, d in self.drones.items()},
                "mocap": None if r is None else {
                    "frames": r.frames, "skipped": self.frames_skipped,
                    "bad_bodies": r.bad_bodies, "read_errors": r.errors,
                    "bad_datagrams": getattr(r.source, "bad", 0),
                    "unknown_bodies": sorted(self.unknown_bodies)}}

    def write_report(self, path: str) -> None:
        try:
            with open(path, "w") as f:
                json.dump(self.report(), f, indent=1)
        except OSError as exc:
            log.error("could not write the report %s: %s", path, exc)

    def _decode_quiet(self, key, payload):
        try:
            return hm.decode(key, payload)
        except hm.Invalid:
            return None

    def _publish_state(self, d: Drone) -> None:
        d.dirty = False
        try:
            self.ch.publish(hm.state_key(self.cfg.run, d.robot), d.state())
        except Exception as exc:
            log.debug("state publish failed: %s", exc)

    def _publish_status(self) -> None:
        drones = [{"robot": d.robot, "uri": d.uri, "flight": d.flight, "reason": d.reason}
                  for d in self.drones.values()]
        try:
            self.ch.publish(hm.gateway_key(self.cfg.run, self.cfg.radio),
                            hm.GatewayStatus(self.cfg.radio, drones))
        except Exception as exc:
            log.debug("status publish failed: %s", exc)

    def _shutdown(self) -> None:
        """Land every airborne drone and wait for it (closing a link sends a zero-thrust
        setpoint: it must never happen in the air)."""
        now = time.monotonic()
        for d in self.drones.values():
            if d.flight in ("takeoff", "flying", "hover") and d.cf is not None:
                d._land(now, "gateway stopping")
        longest = max([d._phase_end for d in self.drones.values() if d.flight == "landing"],
                      default=now)
        deadline = longest + SHUTDOWN_GRACE_S
        self._loop(until=lambda t: t >= deadline or not any(
            d.flight in AIRBORNE and d.cf is not None for d in self.drones.values()))
        for d in self.drones.values():
            self._publish_state(d)


def factory_needs_drivers(factory) -> bool:
    return getattr(factory, "needs_drivers", True)
