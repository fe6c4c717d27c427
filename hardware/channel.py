"""One zenoh session for the gateway channel (hardware.messages), with the Bus's habits:
callbacks only enqueue raw samples, decoding and validation happen on the consumer's
thread, anything invalid or replayed is dropped and counted, sessions close in `finally`."""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections import Counter

import zenoh

from transport.config import SessionSettings
from transport.freshness import Freshness, new_incarnation
from transport.session import SessionHolder, wait_remote_subscriber

from . import messages as hm

log = logging.getLogger("rtt.hw.channel")


class HwChannel(SessionHolder):
    def __init__(self, settings: SessionSettings, run: str, src: str,
                 alive: tuple[str, int] | None = None,
                 congestion: zenoh.CongestionControl = zenoh.CongestionControl.DROP):
        """`congestion`: DROP by default, so a publisher never blocks (the gateway's loop
        must not); a robot's commands use BLOCK, since a lost one costs a step."""
        super().__init__(settings, run, alive)
        self.src = src
        self._congestion = congestion
        self._seq = itertools.count(time.time_ns() // 1000)
        self._seq_lock = threading.Lock()
        self._fresh = Freshness()
        self.inc = new_incarnation()  # this process's incarnation (transport.freshness)
        self.inbox: queue.Queue = queue.Queue(maxsize=100_000)
        self.rejected = Counter()
        self._last_warn = 0.0

    _name = "channel"

    # ------------------------------------------------------------------ send
    def publish(self, key: str, msg: hm.HwHeader) -> None:
        with self._seq_lock:
            msg.src, msg.seq, msg.inc = self.src, next(self._seq), self.inc
        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(
                key, congestion_control=self._congestion, express=True)
            self._publishers[key] = pub
        pub.put(hm.encode(msg))

    def wait_matching(self, key: str, timeout: float) -> bool:
        """Until a subscriber in another session matches `key` (or timeout)."""
        return wait_remote_subscriber(self.session, key, timeout)

    # ------------------------------------------------------------------ receive
    def subscribe(self, expr: str, sink: queue.Queue | None = None, tag: str = "zenoh") -> None:
        """Samples go to `sink` (default: this channel's inbox) as (tag, key, payload)."""
        sink = self.inbox if sink is None else sink

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                return
            try:
                sink.put_nowait((tag, str(sample.key_expr), sample.payload.to_bytes()))
            except queue.Full:
                pass

        self._subscribers.append(self.session.declare_subscriber(
            expr, on_sample, allowed_origin=zenoh.Locality.REMOTE))

    def decode(self, key: str, payload: bytes) -> hm.HwHeader | None:
        """Validated and fresh (`transport.freshness`: seq above the last of its sender's
        incarnation on its key, by a sane gap), else None, counted."""
        try:
            msg = hm.decode(key, payload)
        except hm.Invalid as exc:
            self._reject(key, str(exc))
            return None
        stale = self._fresh.check(key, msg.inc, msg.seq)
        if stale is not None:
            self._reject(key, ": ".join(stale))
            return None
        return msg

    def recv(self, timeout: float | None) -> tuple[str, hm.HwHeader] | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                _, key, payload = self.inbox.get(timeout=left) if left != 0 else \
                    self.inbox.get_nowait()
            except queue.Empty:
                return None
            msg = self.decode(key, payload)
            if msg is not None:
                return key, msg

    def _reject(self, key: str, why: str) -> None:
        self.rejected[why.split(":")[0]] += 1
        now = time.monotonic()
        if now - self._last_warn > 1.0:
            self._last_warn = now
            log.warning("dropped a message on %s: %s (%d dropped so far)", key, why,
                        sum(self.rejected.values()))
