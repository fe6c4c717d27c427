"""Simulated Crazyflies that speak CRTP over UDP, so real cflib (the gateway, or Bitcraze's
own example scripts) flies them as it would a Crazyflie 2.1 on current firmware.

cflib's UDP link driver (`udp://host:port`) carries exactly one CRTP packet per datagram, so
a simulated drone is a UDP socket that answers the packets the firmware would answer:

| port | channel | what |
| --- | --- | --- |
| 15 link control | 0 echo, 1 source, 3 null | link probe ("Bitcraze Crazyflie"), latency pings, bandwidth tests |
| 13 platform | 1 version, 0 commands | protocol version (12), firmware name, legacy arming |
| 5 log | 0 TOC v2, 1 settings, 2 data | the firmware's log TOC (hardware.cf_log, cf_toc.tsv), blocks, periodic data |
| 2 param | 0 TOC v2, 1 read, 2 write, 3 misc | the firmware's parameter TOC and types, set by name, persistent and default values (hardware.cf_params) |
| 4 memory | 0 info, 1 read, 2 write | trajectory memory, memory tester (hardware.cf_memory) |
| 3 commander | 0 | RPYT; thrust 0 (what `close_link` sends) stops the motors |
| 7 generic commander | 0 setpoints, 1 meta | stop, velocity-world, z-distance, alt-hold, hover (body frame), full state, position (with yaw), manual (hardware.cf_setpoints); notify-setpoint-stop |
| 8 high-level commander | 0 | take-off/land (duration or velocity), go_to (1, 2; linear), stop, define/start trajectory (poly4d), group mask (hardware.cf_planner) |
| 9 supervisor | 0 info, 1 command | state bitfield, arm, crash recovery, emergency stop, emergency-stop watchdog |
| 6 localization | 0 ext position, 1 generic | extpos and extpose (the estimate follows them, hardware.cf_localization), legacy emergency stop and its watchdog |

Dynamics are deliberately simple: the drone tracks its setpoint to first order (time
constant `tau`), with the firmware position controller's velocity caps (posCtlPid.xVelMax,
yVelMax, zVelMax × the controller's 1.1 overhead) on position setpoints; a velocity is flown
as given, in the world frame or rotated by the drone's yaw for body-frame (hover) setpoints;
yaw follows a yaw setpoint or integrates a yaw rate. The firmware's rules that matter for
safety are kept: low-level setpoints pre-empt the high-level commander until notify-setpoint-
stop; the commander watchdog levels the drone 0.5 s after the last low-level setpoint and
at 2 s cuts the motors and locks the supervisor until reboot (`reboot()`); an emergency stop,
or an emergency-stop watchdog not renewed within 1 s, cuts the motors and locks; the high-
level commander has no watchdog. Every received setpoint and safety-relevant event is time-
stamped for tests. What still differs from a real Crazyflie: deploy/flight-test.md §10.
"""

from __future__ import annotations

import collections
import logging
import math
import socket
import struct
import threading
import time

import numpy as np

from transport.config import free_ports

from . import cf_localization as loc
from .cf_log import LogPort
from .cf_memory import MemoryPort
from .cf_params import ParamPort
from .cf_planner import Hold, Move, TrajectoryStore, in_group, wrap
from .cf_setpoints import LowLevel, decode_setpoint
from .cf_telemetry import log_value
from .cf_toc import tocs

log = logging.getLogger("rtt.cfsim")

PROTOCOL_VERSION = 12
FIRMWARE_NAME = b"rtt-sim"

# CRTP ports (as in cflib.crtp.crtpstack.CRTPPort).
P_CONSOLE, P_PARAM, P_COMMANDER, P_MEM, P_LOG, P_LOC, P_GENERIC, P_HL, P_SUPERVISOR = (
    0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0x9)
P_PLATFORM, P_LINK = 0xD, 0xF

WDT_LEVEL_S = 0.5  # firmware COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_CUT_S = 2.0  # firmware COMMANDER_WDT_TIMEOUT_SHUTDOWN
ESTOP_WDT_S = 1.0  # firmware DEFAULT_EMERGENCY_STOP_WATCHDOG_TIMEOUT
VEL_MAX_OVERHEAD = 1.1  # firmware position_controller_pid.c velMaxOverhead
YAW_TAU_S = 0.05
# Observations kept per record (about 8 minutes of the path at 200 wake-ups a second).
RECORD_MAX = 100_000
PHYSICS_HZ = 50.0  # at least this often, whatever the log blocks ask
GRAVITY = 9.81
CRASH_SPEED = 2.0  # m/s at impact: a fall from 20 cm (a few cm, as a landing ends, is none)
# With external positioning (extpos), the estimate between two measurements is dead
# reckoning on the IMU, whose accelerometer bias makes it drift: a velocity error growing
# at this rate (m/s², along x), i.e. a position error of DRIFT_ACC·t²/2 since the last
# extpos. 2 mm in 0.2 s, 5 cm in a 1 s dropout, nothing at a 100 Hz feed (5 µm).
DRIFT_ACC = 0.1
RCVBUF = 1 << 21  # a burst of back-to-back packets waits here, not on the floor
# The firmware's link paces what it sends (a radio or USB link carries a few thousand
# packets a second, acknowledged); UDP does not, and a client whose reader thread waits on
# the GIL while its main thread sends loses the datagrams its socket buffer cannot hold.
# So answers leave at most TX_RATE a second, in bursts of TX_BURST.
TX_RATE, TX_BURST = 4000.0, 32
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux: datagrams the socket dropped


def _finite(*values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError("non-finite value")  # dropped and counted by SimCrazyflie._run


def header(port: int, channel: int) -> int:
    return (port & 0xF) << 4 | 3 << 2 | (channel & 0x3)


class SimCrazyflie:
    """One simulated drone on one UDP port. `silent=True`: the socket is bound and reads
    packets but never answers (a drone whose link never comes up). `decks`: the deck.*
    parameters that read 1 (e.g. "bcFlow2")."""

    def __init__(self, name: str, start, port: int = 0, host: str = "127.0.0.1",
                 tau: float = 0.03, vbat: float = 4.1, drain_v_per_s: float = 0.0,
                 silent: bool = False, decks=(), yaw: float = 0.0):
        self.name = name
        self.tau = tau
        self.silent = silent
        self.drain = drain_v_per_s
        self.decks = tuple(decks)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        except OSError:
            pass
        self._sock.bind((host, port))
        self.host, self.port = self._sock.getsockname()
        for opt in (_SO_TIMESTAMPNS, _SO_RXQ_OVFL):
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, opt, 1)
            except OSError:
                pass  # then arrival is stamped when read, drops are not counted
        self._wall_offset = time.time() - time.monotonic()
        self._rx_stamp = time.monotonic()
        self._peer = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"cfsim-{name}", daemon=True)
        self._start = np.array(list(start) + [0.0] * (3 - len(start)), float)[:3]
        self._start_yaw = yaw
        # Observations for tests and benchmarks (monotonic times): low-level setpoint
        # arrivals, events, and the flown path (time, x, y, z, yaw) at every physics step,
        # each the last RECORD_MAX (a long `rtt cfsim` dry run must not grow without end).
        self.setpoint_times: collections.deque = collections.deque(maxlen=RECORD_MAX)
        self.events: collections.deque = collections.deque(maxlen=RECORD_MAX)
        self.path: collections.deque = collections.deque(maxlen=RECORD_MAX)
        self.packets_in = 0
        self.dropped = 0  # malformed packets
        self.rx_overflow = 0  # datagrams lost to a full socket buffer (the kernel's count)
        self._txq: collections.deque = collections.deque()
        self._tokens, self._tx_t = float(TX_BURST), time.monotonic()
        self.echoes = 0
        # (arrival, x, y, z) of the last RECORD_MAX external positions
        self.extpos: collections.deque = collections.deque(maxlen=RECORD_MAX)
        self._vbat = vbat
        self._vbat_override: float | None = None
        self._port_handlers = {P_PLATFORM: self._platform, P_COMMANDER: self._rpyt,
                               P_GENERIC: self._generic, P_HL: self._high_level,
                               P_SUPERVISOR: self._super, P_LOC: self._localization}
        self._boot(self._start)

    def _boot(self, where: np.ndarray) -> None:
        """Power-on state at `where`: what a reboot restores."""
        self.p = np.array(where, float)
        self.v = np.zeros(3)
        self.yaw = self._start_yaw
        self.yaw_rate = 0.0
        self.motors = False
        self.locked = False
        self.crashed = False
        self.armed = True  # a Crazyflie 2.x arms itself
        self._plan = None  # the high-level commander's plan
        self._hold = Hold(self.p, self.yaw)
        self._ll: LowLevel | None = None  # a low-level setpoint holds priority
        self._ll_last = -math.inf
        self._level = False
        self._estop_wdt: float | None = None  # last emergency-stop watchdog notification
        self._last_phys = time.monotonic()
        self._t0 = time.monotonic()
        self.kalman_var = 0.0
        # The estimate is the truth until the first external position arrives (a drone
        # with its own positioning system); from then on the last extpos plus the motion
        # since (the IMU's, with its drift): what the drone flies by and logs.
        self.est_off = np.zeros(3)
        self._ext_t: float | None = None
        self._logs = LogPort()
        self.traj = TrajectoryStore()
        self.mem = MemoryPort(self.traj.memory)
        overrides = {e.full: 0.0 for e in tocs()[1].entries if e.group == "deck"}
        overrides.update({f"deck.{d}": 1.0 for d in self.decks})
        # cf2: 1 MiB of flash. The Kalman estimator and the PID controller: what the
        # firmware's auto-select runs on a drone with a positioning system, which a
        # simulated drone (its position known) stands for.
        overrides.update({"cpu.flash": 1024, "stabilizer.estimator": 2,
                          "stabilizer.controller": 1})
        self.params = ParamPort(overrides, self._param_written)

    # ------------------------------------------------------------------ public
    @property
    def uri(self) -> str:
        return f"udp://{self.host}:{self.port}"

    def start(self) -> "SimCrazyflie":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._sock.close()

    def reboot(self) -> None:
        """Power-cycle: the only way out of a locked supervisor."""
        with self._lock:
            self._boot([self.p[0], self.p[1], 0.0])  # where it lies
            self._event("reboot")

    def set_vbat(self, volts: float | None) -> None:
        """Force the battery reading (None: back to the model)."""
        with self._lock:
            self._vbat_override = volts

    def estimate(self) -> np.ndarray:
        """Where the drone believes it is (stateEstimate.x/y/z)."""
        return self.p + self.est_off

    def snapshot(self) -> dict:
        with self._lock:
            return {"position": self.p.tolist(), "estimate": self.estimate().tolist(),
                    "extpos_age": None if self._ext_t is None
                    else time.monotonic() - self._ext_t,
                    "yaw": self.yaw, "motors": self.motors,
                    "locked": self.locked, "crashed": self.crashed,
                    "ll_active": self._ll is not None, "level": self._level,
                    "vbat": self.battery()}

    def first_event(self, kind: str, after: float = -math.inf) -> float | None:
        with self._lock:
            return next((t for t, k, _ in self.events if k == kind and t >= after), None)

    def flight_stats(self) -> dict:
        """Low-level setpoint stream while flying: count, rate and the longest gap, over the
        windows in which low-level setpoints held priority (take-off and landing are flown
        by the high-level commander, which needs no stream)."""
        with self._lock:
            times = list(self.setpoint_times)
            ends = [t for t, k, _ in self.events if k in ("notify_stop", "motors_off")]
        windows, cur = [], []
        for t in times:
            if cur and any(cur[-1] <= e < t for e in ends):
                windows.append(cur)
                cur = []
            cur.append(t)
        if cur:
            windows.append(cur)
        gaps = [b - a for w in windows for a, b in zip(w, w[1:])]
        span = sum(w[-1] - w[0] for w in windows)
        n = sum(len(w) for w in windows)
        worst = sorted(((b - a, a - windows[0][0]) for w in windows for a, b in zip(w, w[1:])),
                       reverse=True)[:3] if windows else []
        return {"setpoints": n, "windows": len(windows), "span_s": span,
                "worst_gaps": [[round(g, 3), round(at, 3)] for g, at in worst],
                "rate_hz": (n - len(windows)) / span if span > 0 else 0.0,
                "max_gap_s": max(gaps) if gaps else 0.0,
                "p99_gap_s": float(np.percentile(gaps, 99)) if gaps else 0.0}

    # ------------------------------------------------------------------ internals
    def _event(self, kind: str, detail: str = "") -> None:
        self.events.append((time.monotonic(), kind, detail))
        log.debug("%s: %s %s", self.name, kind, detail)

    def battery(self) -> float:
        if self._vbat_override is not None:
            return self._vbat_override
        return self._vbat

    def _send(self, port: int, channel: int, data: bytes) -> None:
        if self.silent or self._peer is None:
            return
        self._txq.append((bytes([header(port, channel)]) + bytes(data), self._peer))
        self._flush(time.monotonic())

    def _flush(self, now: float) -> None:
        """Send what the link's pace allows now (a token bucket of TX_BURST)."""
        self._tokens = min(TX_BURST, self._tokens + (now - self._tx_t) * TX_RATE)
        self._tx_t = now
        while self._txq and self._tokens >= 1.0:
            pkt, peer = self._txq.popleft()
            self._tokens -= 1.0
            try:
                self._sock.sendto(pkt, peer)
            except OSError as exc:
                log.debug("%s: send failed: %s", self.name, exc)

    def _kernel_stamp(self, ancillary) -> float:
        """When the packet reached the socket (the kernel's stamp, on the monotonic clock),
        not when this thread got round to reading it: what a drone's radio would see, even
        when this simulator is starved of CPU."""
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
                sec, nsec = struct.unpack("qq", data[:16])
                return sec + nsec * 1e-9 - self._wall_offset
        return time.monotonic()

    def _next_due(self, now: float) -> float:
        due = self._logs.next_due()
        nxt = now + 1.0 / PHYSICS_HZ if due is None else min(now + 1.0 / PHYSICS_HZ, due)
        if self._txq:
            return max(0.0002, min(nxt - now, (1.0 - self._tokens) / TX_RATE))
        return max(0.001, nxt - now)

    def _recv(self):
        """One datagram (payload, stamp, sender) or None; counts the kernel's drops."""
        raw, anc, _flags, addr = self._sock.recvmsg(64, 128)
        for level, kind, data in anc:
            if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(data) >= 4:
                self.rx_overflow = struct.unpack("I", data[:4])[0]
        return raw, self._kernel_stamp(anc), addr

    def _run(self) -> None:
        while not self._stop.is_set():
            # Wake for the next packet or the next log sample: the dynamics integrate
            # exactly over any interval, so no fixed physics tick is needed.
            self._sock.settimeout(self._next_due(time.monotonic()))
            batch = []
            try:
                batch.append(self._recv())
                # Then drain what queued meanwhile without blocking: a burst (cflib's
                # bandwidth test sends 1000 back to back) is answered at once instead of
                # one physics step per packet, and the socket buffer does not overflow.
                self._sock.settimeout(0.0)
                while len(batch) < 512:
                    batch.append(self._recv())
            except (socket.timeout, BlockingIOError):
                pass
            except OSError:
                if self._stop.is_set():
                    return
            now = time.monotonic()
            if now - self._last_phys > 0.15:
                log.warning("%s: simulation thread stalled %.0f ms", self.name,
                            (now - self._last_phys) * 1e3)
            with self._lock:
                self._rx_stamp = now
                self._physics(now)
                for raw, stamp, addr in batch:
                    self._rx_stamp = stamp
                    self.packets_in += 1
                    if self.silent or not raw:
                        continue
                    self._peer = addr
                    try:
                        self._handle(now, raw[0], raw[1:])
                    except Exception as exc:  # noqa: BLE001 - whatever arrives, the drone flies on
                        self.dropped += 1
                        log.debug("%s: bad packet %r: %s", self.name, raw, exc)
                for pkt in self._logs.due(now, self._t0, self._log_value):
                    self._send(P_LOG, 2, pkt)
                self._flush(time.monotonic())

    # ------------------------------------------------------------------ physics
    def _motors_off(self, why: str) -> None:
        if self.motors:
            self._event("motors_off", why)
        self.motors = False
        self._plan = None
        self._ll = None
        self._level = False
        self.yaw_rate = 0.0

    def _lock_supervisor(self, why: str) -> None:
        """The firmware's supervisor Locked state: motors off until reboot."""
        if not self.locked:
            self._event("locked", why)
        self.locked = True
        self._motors_off(why)

    def _vel_caps(self) -> np.ndarray:
        g = self.params.get
        return VEL_MAX_OVERHEAD * np.array([g("posCtlPid.xVelMax"), g("posCtlPid.yVelMax"),
                                            max(g("posCtlPid.zVelMax"), 0.5)])

    def _track(self, target: np.ndarray, dt: float, caps: np.ndarray | None) -> np.ndarray:
        """Exact first-order step towards target (a late tick cannot overshoot), capped."""
        step = (target - self.estimate()) * (1.0 - math.exp(-dt / self.tau))
        if caps is not None:
            step = np.clip(step, -caps * dt, caps * dt)
        return step

    def _physics(self, now: float) -> None:
        dt = min(0.2, max(0.0, now - self._last_phys))
        self._last_phys = now
        if self._estop_wdt is not None and now - self._estop_wdt > ESTOP_WDT_S:
            self._estop_wdt = None
            self._emergency("emergency-stop watchdog")
        if dt <= 0:
            return
        if self._ext_t is not None and self.motors:
            # Dead reckoning since the last extpos drifts (in flight: a drone at rest on
            # the ground is not integrating an accelerating error in this model).
            self.est_off[0] += DRIFT_ACC * (now - self._ext_t) * dt
        self.kalman_var *= math.exp(-dt / 0.05)
        if self.motors:
            self._vbat = max(3.0, self._vbat - self.drain * dt)
        if not self.motors:
            if self.p[2] > 0:  # falling, integrated exactly (a long tick must not add speed)
                self.v[:2] = 0
                z0, v0 = self.p[2], self.v[2]
                self.p[2] = z0 + v0 * dt - GRAVITY * dt * dt / 2
                self.v[2] = v0 - GRAVITY * dt
                if self.p[2] <= 0.0:
                    impact = math.sqrt(v0 * v0 + 2 * GRAVITY * z0)
                    if impact > CRASH_SPEED:
                        self.crashed = True
                        self._event("crash", f"{-impact:.2f} m/s")
                    self.p[2] = 0.0
                    self.v[:] = 0
            return
        if self._ll is not None:
            age = now - self._ll_last
            if age > WDT_CUT_S:
                self._event("watchdog_cut", f"{age:.2f}")
                self._lock_supervisor("commander watchdog")
                return
            if age > WDT_LEVEL_S and not self._level:
                self._level = True
                self._event("watchdog_level", f"{age:.2f}")
        if self._ll is not None and self._level:
            self.v[:2] *= math.exp(-dt / 1.0)  # level attitude: the drone coasts
            self.v[2] = 0.0
            self.yaw_rate = 0.0
            step = self.v * dt
        elif self._ll is not None:
            step = self._low_level_step(self._ll, dt)
        else:
            plan = self._plan or self._hold
            sp = plan.at(now)
            step = self._track(sp.pos, dt, None)
            dyaw = wrap(sp.yaw - self.yaw) * (1.0 - math.exp(-dt / YAW_TAU_S))
            self.yaw_rate = dyaw / dt
            self.yaw = wrap(self.yaw + dyaw)
            if self._plan is not None and self._plan.finished(now):
                done, self._plan = self._plan, None
                end = done.at(now)
                self._hold = Hold(end.pos, end.yaw)
                if done.kind == "land" and end.pos[2] <= 0.02:
                    self._event("landed", "")
                    self._motors_off("landed")
        self.v = step / dt
        self.p = self.p + step
        self.p[2] = max(0.0, self.p[2])
        self.path.append((now, float(self.p[0]), float(self.p[1]), float(self.p[2]), self.yaw))

    def _low_level_step(self, sp: LowLevel, dt: float) -> np.ndarray:
        caps = self._vel_caps()
        if sp.yaw is not None:
            dyaw = wrap(sp.yaw - self.yaw) * (1.0 - math.exp(-dt / YAW_TAU_S))
            self.yaw_rate = dyaw / dt
        else:
            self.yaw_rate = sp.yaw_rate
        yaw_mid = self.yaw + self.yaw_rate * dt / 2  # body velocities turn with the drone
        self.yaw = wrap(self.yaw + self.yaw_rate * dt)
        step = np.zeros(3)
        if sp.pos is not None:
            target = np.array([sp.pos[0], sp.pos[1], self.p[2]])
            step[:2] = self._track(target, dt, caps)[:2]
        elif sp.vel is not None:
            vx, vy = sp.vel
            if sp.body:
                c, s = math.cos(yaw_mid), math.sin(yaw_mid)
                vx, vy = c * vx - s * vy, s * vx + c * vy
            step[:2] = (vx * dt, vy * dt)
        if sp.z is not None:
            step[2] = self._track(np.array([0, 0, sp.z]) + self.estimate() * [1, 1, 0], dt,
                                  caps)[2]
        elif sp.vz is not None:
            step[2] = sp.vz * dt
        return step

    def _setpoint(self, now: float, sp: LowLevel | None) -> None:
        if sp is not None and not all(np.isfinite(v).all() for v in (
                sp.pos, sp.vel, sp.z, sp.vz, sp.yaw, sp.yaw_rate) if v is not None):
            raise ValueError("non-finite setpoint")  # dropped and counted by _run
        if self.locked:
            return
        if sp is None:  # a stop setpoint
            self._ll = None
            self._motors_off("stop setpoint")
            return
        self.setpoint_times.append(self._rx_stamp)
        if self._ll is None:
            self._event("ll_start", sp.kind)
        self._ll, self._level = sp, False
        self._ll_last = now
        if not self.motors:
            self.motors = True
            self._event("motors_on", sp.kind)

    def _start_plan(self, now: float, plan) -> None:
        ends = (plan.at(now), plan.at(now + plan.duration)) if math.isfinite(plan.duration) \
            else ()
        if not ends or not all(np.isfinite(e.pos).all() and math.isfinite(e.yaw) for e in ends):
            raise ValueError("non-finite plan")  # dropped and counted by _run
        self._plan = plan
        if plan.kind == "takeoff" and not self.motors:
            self.motors = True
            self._event("motors_on", "takeoff")
        self._event(plan.kind, f"in {plan.duration:.2f}s")

    def supervisor_bits(self) -> int:
        flying = self.motors and self.p[2] > 0.02
        hl_active = self.motors and self._ll is None and self._plan is not None
        bits = [not self.locked, self.armed, True, not self.locked and not self.crashed,
                flying, False, self.locked, self.crashed, hl_active,
                self._plan is None, False]
        return sum(1 << i for i, b in enumerate(bits) if b)

    def _param_written(self, name: str, value) -> None:
        """Writes that the firmware acts on."""
        self._event("param", f"{name}={value}")
        if name == "kalman.resetEstimation" and value:
            self.kalman_var = 1.0  # the filter restarts from its initial variances
            self.params.set(name, 0)  # the estimator clears the flag once it has reset
        elif name == "stabilizer.stop" and value:
            self._motors_off("stabilizer.stop")

    def _log_value(self, entry) -> float:
        return log_value(self, entry)

    # ------------------------------------------------------------------ CRTP
    def _handle(self, now: float, hdr: int, data: bytes) -> None:
        port, channel = (hdr & 0xF0) >> 4, hdr & 0x3
        if port == P_LINK:
            self._link(now, channel, data)
        elif port == P_PARAM:
            for ch, out in self.params.handle(channel, data):
                self._send(P_PARAM, ch, out)
        elif port == P_LOG:
            for ch, out in self._logs.handle(now, channel, data):
                self._send(P_LOG, ch, out)
        elif port == P_MEM:
            answer = self.mem.handle(channel, data)
            if answer is not None:
                self._send(P_MEM, *answer)
        else:
            handler = self._port_handlers.get(port)
            if handler is not None:
                handler(now, channel, data)

    def _link(self, now, channel, data):
        if channel == 0:  # echo (cflib's latency ping, sys_test's bandwidth test)
            self.echoes += 1
            self._send(P_LINK, 0, data)
        elif channel == 1:  # source: the magic string tells cflib to ask for the version
            self._send(P_LINK, 1, b"Bitcraze Crazyflie" + bytes(12))
        elif channel == 3:  # null packet (scan probe)
            self._send(P_LINK, 3, b"")

    def _platform(self, now, channel, data):
        if channel == 1 and data:
            if data[0] == 0:
                self._send(P_PLATFORM, 1, struct.pack("<Bi", 0, PROTOCOL_VERSION))
            elif data[0] == 1:
                self._send(P_PLATFORM, 1, bytes([1]) + FIRMWARE_NAME)
        elif channel == 0 and data and data[0] == 1:  # legacy arming request
            self.armed = bool(data[1]) if len(data) > 1 else True
            self._send(P_PLATFORM, 0, bytes([1, 1, int(self.armed)]))

    def _rpyt(self, now, channel, data):
        _, _, yawrate, thrust = struct.unpack("<fffH", data[:14])
        if thrust == 0:
            self._setpoint(now, None)
        else:  # attitude flight is not simulated: hold where it is
            est = self.estimate()
            self._setpoint(now, LowLevel("rpyt", pos=est[:2].copy(), z=float(est[2]),
                                         yaw_rate=math.radians(-yawrate)))

    def _generic(self, now, channel, data):
        if channel == 1:
            if data[0] == 0:  # notify setpoint stop: the high-level commander may take over
                if self._ll is not None:
                    self._ll, self._level = None, False
                    self._hold = Hold(self.estimate(), self.yaw)
                    self._plan = None
                    self._event("notify_stop", "")
            return
        # A stop setpoint decodes to None; an unknown type raises (dropped and counted).
        self._setpoint(now, decode_setpoint(data[0], data[1:], self.estimate()))

    def _high_level(self, now, channel, data):
        cmd = data[0]
        if cmd == 0:  # set group mask (deprecated in the firmware: hlCommander.groupmask)
            self.params.set("hlCommander.groupmask", data[1])
            return
        if cmd == 6:  # define trajectory: id, location, type, offset, pieces
            ident, location, kind, offset, n = struct.unpack("<BBBIB", data[1:9])
            self.traj.define(ident, location, kind, offset, n)
            return
        mask = int(self.params.get("hlCommander.groupmask"))
        if not in_group(data[1], mask) or self.locked or not self.armed:
            return
        # The planner goes on from its last setpoint while it flies; a drone at rest starts
        # from its estimate (which an extpos may have moved since it landed or booted).
        start = (self._plan or self._hold).at(now) if self._ll is None and self.motors \
            else None
        pos = start.pos if start is not None else self.estimate()
        yaw = start.yaw if start is not None else self.yaw
        if cmd in (7, 8):  # takeoff_2 / land_2: group, height, yaw, use current yaw, duration
            _, _, height, goal_yaw, cur, duration = struct.unpack("<BBff?f", data[:15])
            _finite(height, goal_yaw, duration)
            self._hl_vertical(now, cmd == 7, pos, yaw, height, yaw if cur else goal_yaw,
                              duration)
        elif cmd in (9, 10):  # with velocity: group, height, relative, yaw, current yaw, v
            _, _, height, rel, goal_yaw, cur, vel = struct.unpack("<BBf?f?f", data[:16])
            _finite(height, goal_yaw, vel)
            if rel:
                height = pos[2] + height if cmd == 9 else pos[2] - height
            vel = vel if vel > 0 else self.params.get(
                "hlCommander.vtoff" if cmd == 9 else "hlCommander.vland")
            self._hl_vertical(now, cmd == 9, pos, yaw, height, yaw if cur else goal_yaw,
                              abs(height - pos[2]) / max(vel, 1e-3))
        elif cmd == 3:  # stop: motors off
            self._event("hl_stop", "")
            if self._ll is None:
                self._motors_off("hl stop")
        elif cmd in (4, 12):  # go_to (2 has the linear flag)
            if cmd == 4:
                _, _, rel, x, y, z, goal_yaw, duration = struct.unpack("<BBBfffff", data[:23])
                linear = False
            else:
                _, _, rel, linear, x, y, z, goal_yaw, duration = struct.unpack(
                    "<BBBBfffff", data[:24])
            _finite(x, y, z, goal_yaw, duration)
            goal = np.array([x, y, z]) + (pos if rel else 0)
            goal_yaw = goal_yaw + yaw if rel else goal_yaw
            if self.motors and self._ll is None:
                self._start_plan(now, Move("goto", pos, yaw, goal, goal_yaw, now, duration,
                                           bool(linear)))
        elif cmd in (5, 13):  # start trajectory
            if cmd == 5:
                _, _, rel, rev, ident, scale = struct.unpack("<BBBBBf", data[:10])
                rel_yaw = False
            else:
                _, _, rel, rel_yaw, rev, ident, scale = struct.unpack("<BBBBBBf", data[:11])
            _finite(scale)
            if self.motors and self._ll is None and ident in self.traj.definitions:
                self._start_plan(now, self.traj.start(ident, now, scale, bool(rev), bool(rel),
                                                      bool(rel_yaw), pos, yaw))

    def _hl_vertical(self, now, takeoff, pos, yaw, height, goal_yaw, duration):
        if not takeoff and not self.motors:
            return
        goal = np.array([pos[0], pos[1], height])
        self._start_plan(now, Move("takeoff" if takeoff else "land", pos, yaw, goal, goal_yaw,
                                   now, duration))

    def _emergency(self, why: str) -> None:
        self._event("estop", why)
        self._lock_supervisor("emergency stop")

    def _super(self, now, channel, data):
        cmd = data[0]
        if channel == 0 and cmd == 0x0C:
            self._send(P_SUPERVISOR, 0, struct.pack("<BH", 0x8C, self.supervisor_bits()))
        elif channel == 1:
            if cmd == 0x03:
                self._emergency("supervisor")
            elif cmd == 0x04:
                self._estop_wdt = now
            elif cmd == 0x01:
                ok = not self.locked
                if ok:
                    self.armed = bool(data[1]) if len(data) > 1 else True
                self._send(P_SUPERVISOR, 1, bytes([0x81, int(ok), int(self.armed)]))
            elif cmd == 0x02:
                if not self.locked:
                    self.crashed = False
                self._send(P_SUPERVISOR, 1, bytes([0x82, int(not self.locked), int(not self.crashed)]))

    def _localization(self, now, channel, data):
        what = loc.decode(channel, data)  # malformed: raises, dropped and counted
        if what is None:
            return
        if what[0] in ("pos", "pose"):
            # The firmware's Kalman takes it as a 1 cm measurement; at mocap rates the
            # estimate is then the measurement, which is what is kept here. A pose's
            # attitude is not used: the simulation has no attitude to correct.
            self.est_off = np.array(what[1], float) - self.p
            self._ext_t = now
            self.extpos.append((self._rx_stamp, *map(float, what[1])))
        elif what[0] == "estop":
            self._emergency("localization")
        else:
            self._estop_wdt = now


class SimFleet:
    """Simulated drones, one per robot of a scenario (at its start, on the ground)."""

    def __init__(self, starts, ports=None, silent=(), **kwargs):
        ports = list(ports) if ports else [0] * len(starts)
        self.drones = [SimCrazyflie(f"cf{i}", s, ports[i], silent=i in set(silent), **kwargs)
                       for i, s in enumerate(starts)]

    @property
    def uris(self) -> list[str]:
        return [d.uri for d in self.drones]

    def __enter__(self) -> "SimFleet":
        for d in self.drones:
            d.start()
        return self

    def __exit__(self, *exc) -> None:
        for d in self.drones:
            d.stop()

    def stats(self) -> dict:
        return {d.name: {**d.flight_stats(), "events": [(round(t - d._t0, 4), k, x)
                                                       for t, k, x in d.events]}
                for d in self.drones}


def free_udp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    return free_ports(n, host, socket.SOCK_DGRAM)
