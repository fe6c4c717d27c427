"""The simulated drones' motion-capture system: what a Vicon or OptiTrack is to a flight,
for `rtt cfsim`. It streams the drones' true positions (plus noise) to the gateway over
UDP, one frame per datagram, at a fixed rate; a dropout window leaves a body out of the
frames, as a system that has lost a body's markers does.

Wire: a JSON object per datagram, {"seq": n, "t": sender's monotonic time, "bodies":
{name: [x, y, z, qx, qy, qz, qw]}}; anything else is dropped and counted by the receiver.
Body names are the simulated drones' (cf0, cf1, …).

The publisher also measures what the gateway made of its frames: every extpos a drone
receives is matched to the frame it came from (the noise makes each sent position unique),
which gives the extpos rate and the latency mocap → drone.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from .mocap import Body

log = logging.getLogger("rtt.cfsim.mocap")

MAX_DATAGRAM = 65507


@dataclass
class Dropout:
    robot: int
    after_s: float  # seconds after the drone's streaming flight began (its first setpoint)
    duration_s: float

    @classmethod
    def parse(cls, text: str) -> "Dropout":
        """ROBOT:AFTER_S:DURATION_S, e.g. 0:3:1"""
        try:
            r, a, d = text.split(":")
            out = cls(int(r), float(a), float(d))
        except ValueError:
            raise ValueError(f"mocap dropout {text!r}: expected ROBOT:AFTER_S:DURATION_S") \
                from None
        if out.after_s < 0 or out.duration_s <= 0:
            raise ValueError(f"mocap dropout {text!r}: times must be positive")
        return out


class SimMocapPublisher:
    def __init__(self, fleet, target: tuple[str, int], rate_hz: float = 100.0,
                 noise_m: float = 0.0005, dropouts=(), seed: int = 0):
        self.fleet, self.target, self.period = fleet, target, 1.0 / rate_hz
        self.noise = noise_m
        self.dropouts = list(dropouts)
        self._rng = np.random.default_rng([seed, 77])
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self._sent: list[dict] = [{} for _ in fleet.drones]  # float32 position → send time
        self.frames = 0
        self.dropped_windows: list[dict] = []
        self._thread = threading.Thread(target=self._run, name="sim-mocap", daemon=True)

    def __enter__(self) -> "SimMocapPublisher":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()

    def _hidden(self, i: int, d, now: float) -> bool:
        for w in self.dropouts:
            if w.robot != i:
                continue
            began = d.first_event("ll_start")
            if began is not None and began + w.after_s <= now < began + w.after_s + w.duration_s:
                return True
        return False

    def _run(self) -> None:
        nxt = time.monotonic()
        while not self._stop.is_set():
            nxt += self.period
            delay = nxt - time.monotonic()
            if delay < -self.period:  # stalled: skip the frames missed, as a camera does
                nxt = time.monotonic()
            elif self._stop.wait(max(0.0, delay)):
                return
            now = time.monotonic()
            bodies = {}
            for i, d in enumerate(self.fleet.drones):
                if self._hidden(i, d, now):
                    continue
                with d._lock:
                    p, yaw = d.p.copy(), d.yaw
                p = (p + self._rng.normal(0.0, self.noise, 3)).astype(np.float32)
                sent = self._sent[i]
                sent[p.tobytes()] = now
                if len(sent) > 20000:  # keep the last 10 000 frames' (100 s at 100 Hz)
                    for k in list(sent)[:10000]:
                        del sent[k]
                bodies[d.name] = [*map(float, p), 0.0, 0.0, math.sin(yaw / 2),
                                  math.cos(yaw / 2)]
            self.frames += 1
            msg = json.dumps({"seq": self.frames, "t": now, "bodies": bodies}).encode()
            try:
                self._sock.sendto(msg, self.target)
            except OSError as exc:  # no gateway listening yet: frames are lost, as on a LAN
                log.debug("mocap frame not sent: %s", exc)

    def stats(self) -> dict:
        """Per drone: extpos received, rate, and latency (frame sent → extpos arrived)."""
        out = {}
        for i, d in enumerate(self.fleet.drones):
            with d._lock:
                got = list(d.extpos)
            lat = []
            for stamp, x, y, z in got:
                sent = self._sent[i].get(np.array([x, y, z], np.float32).tobytes())
                if sent is not None:
                    lat.append(stamp - sent)
            times = [g[0] for g in got]
            gaps = np.diff(times) if len(times) > 1 else np.array([0.0])
            out[d.name] = {
                "frames_sent": self.frames, "extpos": len(got), "matched": len(lat),
                "rate_hz": (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0,
                "max_gap_s": float(gaps.max()),
                "latency_ms_median": float(np.median(lat) * 1e3) if lat else None,
                "latency_ms_p95": float(np.percentile(lat, 95) * 1e3) if lat else None,
                "latency_ms_max": float(np.max(lat) * 1e3) if lat else None}
        return out


class SimMocapSource:
    """The gateway's end: a bound UDP socket (`hostname` is HOST:PORT), frames decoded into
    Bodies; a malformed datagram is dropped and counted."""

    def __init__(self, where: str):
        host, _, port = where.rpartition(":")
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host or "127.0.0.1", int(port)))
        self.bad = 0

    def next_frame(self, timeout: float) -> dict[str, Body] | None:
        self._sock.settimeout(timeout)
        try:
            raw = self._sock.recv(MAX_DATAGRAM)
        except socket.timeout:
            return None
        try:
            msg = json.loads(raw)
            return {str(k): Body(tuple(map(float, v[:3])), tuple(map(float, v[3:7])))
                    for k, v in msg["bodies"].items() if len(v) == 7}
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            self.bad += 1
            if self.bad == 1 or self.bad % 100 == 0:
                log.warning("bad mocap datagram dropped (%d so far): %s", self.bad, exc)
            return None

    def close(self) -> None:
        self._sock.close()
