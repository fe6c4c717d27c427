"""Bus: one process's zenoh session, with the codec, the link gate and liveliness around it.

```python
with Bus(loopback_settings(p0, [p1]), run, "robot/0", gate=LinkGate(now)) as bus:
    bus.subscribe(keys.team_exprs(run)[1])
    bus.publish(keys.robot_health(run, 0), Health(0, step, "nominal", 0, [0], term, t=t))
    msg = bus.recv(timeout=0.1)
```
Zenoh callbacks only enqueue the raw sample; decoding, validation, gating and counting
happen on the caller's thread in `recv`/`drain`.
"""

from __future__ import annotations

import collections
import itertools
import logging
import queue
import threading
import time
from typing import Any, Iterable

import msgspec
import zenoh

from . import keys
from .codec import DEFAULT_LIMITS, Decoder, Limits, RejectCounter, Rejected, encode
from .config import SessionSettings
from .gate import IN, OUT, PASS, LinkGate
from .freshness import new_incarnation
from .membership import MembershipWatcher
from .session import SessionHolder, wait_remote_subscriber
from .messages import Header

log = logging.getLogger("transport.bus")

QUEUE_FULL = "queue_full"  # a sample lost because the receive queue was full

class Bus(SessionHolder):
    def __init__(
        self,
        settings: SessionSettings,
        run: str,
        src: str,
        *,
        gate: LinkGate | None = None,
        limits: Limits = DEFAULT_LIMITS,
        alive: tuple[str, Any] | None = None,
        seq_start: int | None = None,
        queue_size: int = 100_000,
        congestion: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
        express: bool = True,
        robots: Iterable[int] | None = None,
    ):
        """`src`: "world" or "robot/<id>", the sender this process publishes as.
        `alive`: (role, id) to declare a liveliness token for, or None.
        `seq_start`: first sequence number; by default wall-clock µs, so a restarted process
        keeps increasing past what receivers saw from its previous life.
        `congestion`: BLOCK by default, since a lost Tick would stall lockstep.
        `express`: send without batching (lower latency, small messages).
        `gate`: the robot's radio, both ways (wall clock; lockstep passes none and judges
        each message at its receiver, `transport.gate.LockstepRadio`).
        `robots`: the scenario's robot ids; messages on keys of any other id are dropped
        (`codec.UNKNOWN_ROBOT`). None: no roster (tools, tests)."""
        super().__init__(settings, keys.check_run(run), alive)
        self.src = src
        self.gate = gate
        self.counter = RejectCounter()
        self.decoder = Decoder(limits, run=self.run, counter=self.counter, robots=robots)
        # This process's incarnation (see transport.freshness): never 0, which means "a
        # sender older than the field".
        self.inc = new_incarnation()
        start = time.time_ns() // 1000 if seq_start is None else int(seq_start)
        self._seq = itertools.count(start)
        self._seq_lock = threading.Lock()
        self._raw: queue.Queue = queue.Queue(maxsize=queue_size)
        self._ready: collections.deque = collections.deque()
        self._congestion = congestion
        self._express = express
        self._watcher: MembershipWatcher | None = None
        self.overflow = 0  # samples lost because the raw queue was full
        self.sent = 0

    # ---------------------------------------------------------------- lifecycle
    _name = "bus"

    def _forget(self) -> list:
        watcher, self._watcher = self._watcher, None
        return [watcher, *super()._forget()]

    # ---------------------------------------------------------------- sending
    def _publisher(self, key: str) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key, congestion_control=self._congestion, express=self._express)
            self._publishers[key] = pub
        return pub

    def _put(self, key: str, payload: bytes) -> None:
        self._publisher(key).put(payload)
        self.sent += 1

    def stamp(self, key: str, msg: Header) -> Header:
        """A copy of `msg` with this bus's `src` and its next `seq`."""
        sender = keys.parse(key).sender
        if sender != self.src:
            raise ValueError(f"{self.src} may not publish on {key} (a key of {sender})")
        with self._seq_lock:
            seq = next(self._seq)
        return msgspec.structs.replace(msg, src=self.src, seq=seq, inc=self.inc)

    def publish(self, key: str, msg: Header) -> str:
        """Stamp, encode and send (through the gate for team keys). Returns the gate's verdict:
        "pass" (sent), "hold" (delayed; a later recv/drain/poll sends it) or "drop"."""
        key = str(key)
        return self.publish_raw(key, encode(self.stamp(key, msg)))

    def publish_raw(self, key: str, payload: bytes) -> str:
        """Send bytes as they are (gate still applies): tests and tools only."""
        key = str(key)
        verdict = self.gate.admit(OUT, key, payload) if self.gate is not None else PASS
        if verdict == PASS:
            self._put(key, payload)
        return verdict

    def wait_matching(self, key: str, timeout: float) -> bool:
        """Until a subscriber in another session matches `key`."""
        return wait_remote_subscriber(self.session, key, timeout)

    # ---------------------------------------------------------------- receiving
    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self._raw.put_nowait(sample)
        except queue.Full:
            self.overflow += 1

    def subscribe(self, key_expr: str | Iterable[str], *, local: bool = False) -> list:
        """Subscribe; samples go to this bus's one queue. `local=False` skips what this very
        session publishes (a robot does not need its own radio echo). Returns the
        subscribers, for `unsubscribe`."""
        exprs = [key_expr] if isinstance(key_expr, str) else list(key_expr)
        origin = zenoh.Locality.ANY if local else zenoh.Locality.REMOTE
        subs = [self.session.declare_subscriber(expr, self._on_sample, allowed_origin=origin)
                for expr in exprs]
        self._subscribers.extend(subs)
        return subs

    def unsubscribe(self, subs: list) -> None:
        for sub in subs:
            if sub in self._subscribers:
                self._subscribers.remove(sub)
                sub.undeclare()

    def _decode(self, key: str, payload: bytes) -> Header | None:
        try:
            return self.decoder.decode(key, payload)
        except Rejected:
            return None

    def poll(self) -> int:
        """Release messages the gate held that are now due; returns how many."""
        if self.gate is None:
            return 0
        released = self.gate.poll()
        for direction, key, payload in released:
            if direction == OUT:
                self._put(key, payload)
            else:
                msg = self._decode(key, payload)
                if msg is not None:
                    self._ready.append((key, msg))
        return len(released)

    def _take(self, sample) -> tuple[str, Header] | None:
        if sample.kind == zenoh.SampleKind.DELETE:
            return None
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        if self.gate is not None and self.gate.admit(IN, key, payload) != PASS:
            return None
        msg = self._decode(key, payload)
        return None if msg is None else (key, msg)

    def recv_keyed(self, timeout: float | None = None) -> tuple[str, Header] | None:
        """Next valid message with its key, waiting up to `timeout` s (None: forever)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self.poll()
            if self._ready:
                return self._ready.popleft()
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                # one non-blocking look so timeout=0 still reads what is already queued
                try:
                    sample = self._raw.get_nowait()
                except queue.Empty:
                    return None
            else:
                wait = left
                if self.gate is not None and self.gate.pending:
                    wait = 0.005 if wait is None else min(wait, 0.005)  # held messages come due
                try:
                    sample = self._raw.get(timeout=wait)
                except queue.Empty:
                    continue
            item = self._take(sample)
            if item is not None:
                return item

    def recv(self, timeout: float | None = None) -> Header | None:
        item = self.recv_keyed(timeout)
        return None if item is None else item[1]

    def drain_keyed(self) -> list[tuple[str, Header]]:
        """Everything already received and valid, without waiting."""
        self.poll()
        out = list(self._ready)
        self._ready.clear()
        while True:
            try:
                sample = self._raw.get_nowait()
            except queue.Empty:
                return out
            item = self._take(sample)
            if item is not None:
                out.append(item)

    def drain(self) -> list[Header]:
        return [m for _, m in self.drain_keyed()]

    @property
    def rejected(self) -> int:
        """Messages dropped on arrival: those the codec rejected (by reason, in `counter`)
        and those that found the receive queue full (`overflow`; counted in the Zenoh
        callback, which only enqueues). metrics.json's `messages_rejected` sums these."""
        return self.counter.total + self.overflow

    @property
    def rejected_by(self) -> dict[str, int]:
        """`rejected` by reason (`codec.REASONS`, and `queue_full` for overflow)."""
        out = self.counter.snapshot()
        if self.overflow:
            out[QUEUE_FULL] = self.overflow
        return out

    # ---------------------------------------------------------------- liveliness
    def watcher(self) -> MembershipWatcher:
        """This bus's membership watcher (created on first use, closed with the bus)."""
        if self._watcher is None:
            self._watcher = MembershipWatcher(self.session, self.run)
        return self._watcher
