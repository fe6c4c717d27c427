"""Simulated Crazyflies that speak CRTP over UDP, so the gateway runs real cflib against them.

cflib's UDP link driver (`udp://host:port`) carries exactly one CRTP packet per datagram, so
a simulated drone is a UDP socket that answers the packets the firmware would answer. We
implement the subset cflib touches during link setup and flight:

| port | channel | what |
| --- | --- | --- |
| 15 link control | 0 echo, 1 source, 3 null | link probe ("Bitcraze Crazyflie"), latency pings |
| 13 platform | 1 version, 0 commands | protocol version (12), firmware name, legacy arming |
| 5 log | 0 TOC v2, 1 settings, 2 data | TOC info/items (CRC = CRC32 of the TOC, so cflib's TOC cache hits), create/append/start/stop/delete/reset blocks, periodic data |
| 2 param | 0 TOC v2, 1 read, 2 write, 3 misc | values, writes echoed |
| 4 memory | 0 info | zero memories |
| 3 commander | 0 | RPYT; thrust 0 (what `close_link` sends) stops the motors |
| 7 generic commander | 0 setpoints, 1 meta | stop, position, velocity-world, hover; notify-setpoint-stop |
| 8 high-level commander | 0 | takeoff, land, go_to (1 and 2), stop, group mask |
| 9 supervisor | 0 info, 1 command | state bitfield, arm, crash recovery, emergency stop |
| 6 localization | 1 generic | legacy emergency stop |

Dynamics are deliberately simple: a position setpoint is tracked to first order with time
constant `tau` (speed-capped); a velocity setpoint is flown as given; high-level trajectories
are smoothstep interpolations. The firmware's rules that matter for safety are kept: low-level
setpoints pre-empt the high-level commander until notify-setpoint-stop; the commander
watchdog levels the drone 0.5 s after the last low-level setpoint and cuts the motors at 2 s;
an emergency stop cuts the motors and locks the drone; the high-level commander has no
watchdog. Every received setpoint and safety-relevant event is time-stamped for tests.

Its size (about 640 lines): one drone's firmware, port by port as in the table; split
by port, the link, watchdog and supervisor state every port shares would be scattered.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from transport.config import free_ports

log = logging.getLogger("rtt.cfsim")

PROTOCOL_VERSION = 12
FIRMWARE_NAME = b"rtt-sim"

# CRTP ports (as in cflib.crtp.crtpstack.CRTPPort).
P_CONSOLE, P_PARAM, P_COMMANDER, P_MEM, P_LOG, P_LOC, P_GENERIC, P_HL, P_SUPERVISOR = (
    0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0x9)
P_PLATFORM, P_LINK = 0xD, 0xF

WDT_LEVEL_S = 0.5  # firmware COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_CUT_S = 2.0  # firmware COMMANDER_WDT_TIMEOUT_SHUTDOWN
PHYSICS_HZ = 50.0  # at least this often, whatever the log blocks ask
GRAVITY = 9.81
ENOENT, E2BIG, EEXIST, ENOMEM = 2, 7, 17, 12
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux

# (group, name, log type id): 1 u8, 2 u16, 4 i8, 7 float.
LOG_TOC = [
    ("stateEstimate", "x", 7), ("stateEstimate", "y", 7), ("stateEstimate", "z", 7),
    ("stateEstimate", "vx", 7), ("stateEstimate", "vy", 7), ("stateEstimate", "vz", 7),
    ("pm", "vbat", 7), ("pm", "state", 4), ("supervisor", "info", 2),
]
LOG_PACK = {1: "<B", 2: "<H", 3: "<I", 4: "<b", 5: "<h", 6: "<i", 7: "<f", 8: "<e"}
# (group, name, param type id, value): 0x08 u8, 0x06 float; 0x40 marks read-only.
PARAM_TOC = [
    ("commander", "enHighLevel", 0x08, 1), ("stabilizer", "estimator", 0x08, 2),
    ("stabilizer", "controller", 0x08, 1), ("kalman", "resetEstimation", 0x08, 0),
    ("supervisor", "infdmp", 0x08, 0), ("sim", "tau", 0x06, 0.03),
]
PARAM_PACK = {0x08: "<B", 0x09: "<H", 0x0A: "<I", 0x00: "<b", 0x01: "<h", 0x02: "<i",
              0x05: "<e", 0x06: "<f", 0x07: "<d"}


def _toc_crc(entries) -> int:
    """Stands in for the firmware's TOC hash: equal TOCs give equal CRCs (cache hits)."""
    blob = b"".join(bytes([e[2]]) + e[0].encode() + b"\0" + e[1].encode() + b"\0"
                    for e in entries)
    return zlib.crc32(blob) & 0xFFFFFFFF


LOG_CRC = _toc_crc(LOG_TOC)
PARAM_CRC = _toc_crc(PARAM_TOC)


def header(port: int, channel: int) -> int:
    return (port & 0xF) << 4 | 3 << 2 | (channel & 0x3)


def smoothstep(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * (3.0 - 2.0 * s)


@dataclass
class _Trajectory:
    start: np.ndarray
    goal: np.ndarray
    t0: float
    duration: float
    kind: str  # takeoff | land | goto

    def at(self, now: float) -> np.ndarray:
        s = smoothstep((now - self.t0) / self.duration) if self.duration > 0 else 1.0
        return self.start + (self.goal - self.start) * s

    def finished(self, now: float) -> bool:
        return now >= self.t0 + self.duration


@dataclass
class _LogBlock:
    ident: int
    items: list = field(default_factory=list)  # (toc index, fetch type)
    period_s: float = 0.0
    next_t: float = 0.0
    running: bool = False


class SimCrazyflie:
    """One simulated drone on one UDP port. `silent=True`: the socket is bound and reads
    packets but never answers (a drone whose link never comes up)."""

    def __init__(self, name: str, start, port: int = 0, host: str = "127.0.0.1",
                 tau: float = 0.03, vbat: float = 4.1, drain_v_per_s: float = 0.0,
                 silent: bool = False, max_speed: float = 3.0):
        self.name = name
        self.tau = tau
        self.max_speed = max_speed
        self.silent = silent
        self.drain = drain_v_per_s
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self.host, self.port = self._sock.getsockname()
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        except OSError:
            pass  # then arrival is stamped when read
        self._wall_offset = time.time() - time.monotonic()
        self._rx_stamp = time.monotonic()
        self._peer = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"cfsim-{name}", daemon=True)
        start = np.array(list(start) + [0.0] * (3 - len(start)), float)[:3]
        self.p = start.copy()
        self.v = np.zeros(3)
        self.motors = False
        self.locked = False
        self.crashed = False
        self.armed = True  # a Crazyflie 2.x arms itself
        self._vbat = vbat
        self._vbat_override: float | None = None
        self._traj: _Trajectory | None = None  # the high-level commander's plan
        self._ll_active = False  # a low-level setpoint holds priority
        self._ll_kind = ""
        self._ll_value = np.zeros(3)
        self._ll_last = -math.inf
        self._hold = start.copy()  # what the drone holds when nobody commands it
        self._level = False
        self._blocks: dict[int, _LogBlock] = {}
        self._params = {i: e[3] for i, e in enumerate(PARAM_TOC)}
        self._last_phys = time.monotonic()
        self._t0 = time.monotonic()
        # Observations for tests (monotonic times): low-level setpoint arrivals and events.
        self.setpoint_times: list[float] = []
        self.events: list[tuple[float, str, str]] = []
        self.packets_in = 0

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

    def set_vbat(self, volts: float | None) -> None:
        """Force the battery reading (None: back to the model)."""
        with self._lock:
            self._vbat_override = volts

    def snapshot(self) -> dict:
        with self._lock:
            return {"position": self.p.tolist(), "motors": self.motors, "locked": self.locked,
                    "crashed": self.crashed, "ll_active": self._ll_active,
                    "level": self._level, "vbat": self._battery()}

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

    def _battery(self) -> float:
        if self._vbat_override is not None:
            return self._vbat_override
        return self._vbat

    def _send(self, port: int, channel: int, data: bytes) -> None:
        if self.silent or self._peer is None:
            return
        try:
            self._sock.sendto(bytes([header(port, channel)]) + bytes(data), self._peer)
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
        due = [b.next_t for b in self._blocks.values() if b.running]
        return max(0.001, min([now + 1.0 / PHYSICS_HZ] + due) - now)

    def _run(self) -> None:
        while not self._stop.is_set():
            # Wake for the next packet or the next log sample: the dynamics integrate
            # exactly over any interval, so no fixed physics tick is needed.
            self._sock.settimeout(self._next_due(time.monotonic()))
            try:
                raw, anc, _flags, addr = self._sock.recvmsg(64, 64)
                stamp = self._kernel_stamp(anc)
            except socket.timeout:
                raw = None
            except OSError:
                if self._stop.is_set():
                    return
                raw = None
            now = time.monotonic()
            self._rx_stamp = stamp if raw else now
            if now - self._last_phys > 0.15:
                log.warning("%s: simulation thread stalled %.0f ms", self.name,
                            (now - self._last_phys) * 1e3)
            with self._lock:
                self._physics(now)
                if raw:
                    self.packets_in += 1
                    if not self.silent:
                        self._peer = addr
                        try:
                            self._handle(now, raw[0], raw[1:])
                        except (struct.error, IndexError, ValueError) as exc:
                            log.debug("%s: bad packet %r: %s", self.name, raw, exc)
                self._emit_logs(now)

    # ------------------------------------------------------------------ physics
    def _motors_off(self, why: str) -> None:
        if self.motors:
            self._event("motors_off", why)
        self.motors = False
        self._traj = None
        self._ll_active = False
        self._level = False

    def _physics(self, now: float) -> None:
        dt = min(0.2, max(0.0, now - self._last_phys))
        self._last_phys = now
        if dt <= 0:
            return
        if self.motors:
            self._vbat = max(3.0, self._vbat - self.drain * dt)
        if not self.motors:
            if self.p[2] > 0:  # falling
                self.v[:2] = 0
                self.v[2] -= GRAVITY * dt
                self.p[2] = max(0.0, self.p[2] + self.v[2] * dt)
                if self.p[2] == 0.0:
                    if self.v[2] < -1.0:
                        self.crashed = True
                        self._event("crash", f"{self.v[2]:.2f} m/s")
                    self.v[:] = 0
            return
        if self._ll_active:
            age = now - self._ll_last
            if age > WDT_CUT_S:
                self._event("watchdog_cut", f"{age:.2f}")
                self._motors_off("watchdog")
                return
            if age > WDT_LEVEL_S and not self._level:
                self._level = True
                self._event("watchdog_level", f"{age:.2f}")
        if self._ll_active and self._level:
            self.v[:2] *= math.exp(-dt / 1.0)  # level attitude: the drone coasts
            self.v[2] = 0.0
            self.p += self.v * dt
        elif self._ll_active and self._ll_kind == "velocity":
            self.v = self._ll_value.copy()
            self.p += self.v * dt
        else:
            target = self._ll_value if self._ll_active else (
                self._traj.at(now) if self._traj is not None else self._hold)
            # Exact first-order step, so a late physics tick cannot make it overshoot.
            step = (target - self.p) * (1.0 - math.exp(-dt / self.tau))
            speed = float(np.linalg.norm(step)) / dt
            if speed > self.max_speed:
                step *= self.max_speed / speed
            self.v = step / dt
            self.p = self.p + step
            if self._ll_active:
                pass
            elif self._traj is not None and self._traj.finished(now):
                self._hold = self._traj.goal.copy()
                if self._traj.kind == "land" and self._traj.goal[2] <= 0.02:
                    self._event("landed", "")
                    self._motors_off("landed")
                self._traj = None
        self.p[2] = max(0.0, self.p[2])

    def _setpoint(self, now: float, kind: str, value) -> None:
        if self.locked:
            return
        if kind == "stop":
            self._ll_active = False
            self._motors_off("stop setpoint")
            return
        self.setpoint_times.append(self._rx_stamp)
        if not self._ll_active:
            self._event("ll_start", kind)
        self._ll_active, self._ll_kind, self._level = True, kind, False
        self._ll_value = np.array(value, float)
        self._ll_last = now
        if not self.motors:
            self.motors = True
            self._event("motors_on", kind)

    def _hl(self, now: float, kind: str, goal, duration: float) -> None:
        if self.locked or not self.armed:
            return
        start = self._traj.at(now) if self._traj is not None else self.p.copy()
        self._traj = _Trajectory(start, np.array(goal, float), now, max(0.0, duration), kind)
        if kind == "takeoff" and not self.motors:
            self.motors = True
            self._event("motors_on", "takeoff")
        self._event(kind, f"{[round(float(g), 3) for g in goal]} in {duration:.2f}s")

    def _supervisor_bits(self) -> int:
        flying = self.motors and self.p[2] > 0.02
        hl_active = self.motors and not self._ll_active and self._traj is not None
        bits = [not self.locked, self.armed, True, not self.locked and not self.crashed,
                flying, False, self.locked, self.crashed, hl_active,
                self._traj is None, False]
        return sum(1 << i for i, b in enumerate(bits) if b)

    # ------------------------------------------------------------------ CRTP
    def _handle(self, now: float, hdr: int, data: bytes) -> None:
        port, channel = (hdr & 0xF0) >> 4, hdr & 0x3
        handler = {
            P_LINK: self._link, P_PLATFORM: self._platform, P_LOG: self._log,
            P_PARAM: self._param, P_MEM: self._mem, P_COMMANDER: self._rpyt,
            P_GENERIC: self._generic, P_HL: self._high_level, P_SUPERVISOR: self._super,
            P_LOC: self._localization,
        }.get(port)
        if handler is not None:
            handler(now, channel, data)

    def _link(self, now, channel, data):
        if channel == 0:  # echo (cflib's latency ping)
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

    def _toc(self, port, data, entries, crc):
        cmd = data[0]
        if cmd == 3:  # info v2: count, crc, max blocks, max ops
            self._send(port, 0, struct.pack("<BHIBB", 3, len(entries), crc, 16, 128))
        elif cmd == 2:  # item v2
            ident = struct.unpack("<H", data[1:3])[0]
            if ident < len(entries):
                g, n, t = entries[ident][:3]
                self._send(port, 0, struct.pack("<BH", 2, ident) + bytes([t]) + g.encode()
                           + b"\0" + n.encode() + b"\0")

    def _log(self, now, channel, data):
        if channel == 0:
            self._toc(P_LOG, data, LOG_TOC, LOG_CRC)
            return
        if channel != 1:
            return
        cmd = data[0]
        ident = data[1] if len(data) > 1 else 0
        status = 0
        if cmd == 5:  # reset
            self._blocks.clear()
            self._send(P_LOG, 1, bytes([5, 0, 0]))
            return
        if cmd in (6, 7):  # create / append, v2 items: (type byte, id lo, id hi)
            if cmd == 6 and ident in self._blocks:
                status = EEXIST
            elif cmd == 7 and ident not in self._blocks:
                status = ENOENT
            elif cmd == 6 and len(self._blocks) >= 16:
                status = ENOMEM
            else:
                items = []
                for k in range(2, len(data) - 2, 3):
                    fetch = data[k] & 0x0F
                    toc_id = struct.unpack("<H", data[k + 1:k + 3])[0]
                    if toc_id >= len(LOG_TOC) or fetch not in LOG_PACK:
                        status = ENOENT
                        break
                    items.append((toc_id, fetch))
                block = self._blocks.get(ident) or _LogBlock(ident)
                size = sum(struct.calcsize(LOG_PACK[f]) for _, f in block.items + items)
                if status == 0 and size > 26:
                    status = E2BIG
                if status == 0:
                    block.items += items
                    self._blocks[ident] = block
        elif cmd == 2:  # delete
            status = 0 if self._blocks.pop(ident, None) is not None else ENOENT
        elif cmd == 3:  # start, period in 10 ms
            block = self._blocks.get(ident)
            if block is None:
                status = ENOENT
            else:
                block.period_s = max(1, data[2]) * 0.01
                block.next_t = now
                block.running = True
        elif cmd == 4:  # stop
            block = self._blocks.get(ident)
            if block is None:
                status = ENOENT
            else:
                block.running = False
        else:
            return
        self._send(P_LOG, 1, bytes([cmd, ident, status]))

    def _log_value(self, toc_id: int):
        g, n, _ = LOG_TOC[toc_id]
        if g == "stateEstimate":
            return float({"x": self.p[0], "y": self.p[1], "z": self.p[2], "vx": self.v[0],
                          "vy": self.v[1], "vz": self.v[2]}[n])
        if (g, n) == ("pm", "vbat"):
            return self._battery()
        if (g, n) == ("pm", "state"):
            return 3 if self._battery() < 3.1 else 0
        return self._supervisor_bits()

    def _emit_logs(self, now: float) -> None:
        ts = int((now - self._t0) * 1000) & 0xFFFFFF
        for block in self._blocks.values():
            if not block.running or now < block.next_t:
                continue
            block.next_t = max(block.next_t + block.period_s, now - block.period_s)
            body = b""
            for toc_id, fetch in block.items:
                value = self._log_value(toc_id)
                fmt = LOG_PACK[fetch]
                if fmt not in ("<f", "<e"):
                    value = int(value)
                body += struct.pack(fmt, value)
            self._send(P_LOG, 2, bytes([block.ident]) + ts.to_bytes(3, "little") + body)

    def _param(self, now, channel, data):
        if channel == 0:
            self._toc(P_PARAM, data, PARAM_TOC, PARAM_CRC)
        elif channel == 1:  # read: id → id, status, value
            ident = struct.unpack("<H", data[:2])[0]
            if ident in self._params:
                fmt = PARAM_PACK[PARAM_TOC[ident][2] & 0x0F]
                self._send(P_PARAM, 1, data[:2] + bytes([0]) + struct.pack(fmt, self._params[ident]))
        elif channel == 2:  # write: id, value → echoed
            ident = struct.unpack("<H", data[:2])[0]
            if ident in self._params and not PARAM_TOC[ident][2] & 0x40:
                fmt = PARAM_PACK[PARAM_TOC[ident][2] & 0x0F]
                self._params[ident] = struct.unpack(fmt, data[2:2 + struct.calcsize(fmt)])[0]
                if PARAM_TOC[ident][:2] == ("sim", "tau"):
                    self.tau = max(0.005, float(self._params[ident]))
                self._send(P_PARAM, 2, data[:2] + struct.pack(fmt, self._params[ident]))

    def _mem(self, now, channel, data):
        if channel == 0 and data and data[0] == 1:  # number of memories
            self._send(P_MEM, 0, bytes([1, 0]))

    def _rpyt(self, now, channel, data):
        _, _, _, thrust = struct.unpack("<fffH", data[:14])
        if thrust == 0:
            self._setpoint(now, "stop", None)
        else:  # attitude flight is not simulated: hold where it is
            self._setpoint(now, "position", self.p.copy())

    def _generic(self, now, channel, data):
        if channel == 1:
            if data[0] == 0:  # notify setpoint stop: the high-level commander may take over
                if self._ll_active:
                    self._ll_active, self._level = False, False
                    self._hold = self.p.copy()
                    self._traj = None
                    self._event("notify_stop", "")
            return
        kind = data[0]
        if kind == 0:
            self._setpoint(now, "stop", None)
        elif kind == 7:
            x, y, z, _yaw = struct.unpack("<ffff", data[1:17])
            self._setpoint(now, "position", (x, y, z))
        elif kind in (1, 8):
            vx, vy, vz, _ = struct.unpack("<ffff", data[1:17])
            self._setpoint(now, "velocity", (vx, vy, vz))
        elif kind in (5, 10):  # hover: body velocities (yaw stays 0 here) at a height
            vx, vy, _, z = struct.unpack("<ffff", data[1:17])
            self._setpoint(now, "velocity", (vx, vy, (z - self.p[2]) / max(self.tau, 0.1)))
        else:
            self._setpoint(now, "position", self.p.copy())

    def _high_level(self, now, channel, data):
        cmd = data[0]
        if cmd in (7, 8):  # takeoff_2 / land_2: group, height, yaw, use current yaw, duration
            _, _, height, _yaw, _cur, duration = struct.unpack("<BBff?f", data[:15])
            base = self._traj.at(now) if self._traj is not None else self.p
            goal = (base[0], base[1], height)
            self._hl(now, "takeoff" if cmd == 7 else "land", goal, duration)
        elif cmd == 3:  # stop: motors off
            self._event("hl_stop", "")
            if not self._ll_active:
                self._motors_off("hl stop")
        elif cmd in (4, 12):
            if cmd == 4:
                _, _, rel, x, y, z, _yaw, duration = struct.unpack("<BBBfffff", data[:23])
            else:
                _, _, rel, _lin, x, y, z, _yaw, duration = struct.unpack("<BBBBfffff", data[:24])
            goal = np.array([x, y, z]) + (self.p if rel else 0)
            if self.motors:
                self._hl(now, "goto", goal, duration)

    def _emergency(self, why: str) -> None:
        self._event("estop", why)
        self.locked = True
        self._motors_off("emergency stop")

    def _super(self, now, channel, data):
        cmd = data[0]
        if channel == 0 and cmd == 0x0C:
            self._send(P_SUPERVISOR, 0, struct.pack("<BH", 0x8C, self._supervisor_bits()))
        elif channel == 1:
            if cmd == 0x03:
                self._emergency("supervisor")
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
        if channel == 1 and data and data[0] == 3:
            self._emergency("localization")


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
