"""Membership by zenoh liveliness tokens: `rtt/<run>/alive/<role>/<id>`.

A token lives as long as its session: it goes away when the process undeclares it, closes
its session, dies (its TCP link closes at once) or stops answering (after the lease). This
says "the process is alive", not "its radio is up": a link gate cannot cut liveliness, so
reachability within a team is judged from team traffic (Health heartbeats), not from here.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass

import zenoh

from . import keys

JOIN = "join"
LEAVE = "leave"


def declare_alive(session: zenoh.Session, run: str, role: str, ident) -> zenoh.LivelinessToken:
    """Declare this process alive; keep the returned token referenced (undeclare to leave)."""
    return session.liveliness().declare_token(keys.alive(run, role, ident))


@dataclass(frozen=True, slots=True)
class MemberEvent:
    kind: str  # JOIN | LEAVE
    role: str
    ident: str
    at: float  # time.monotonic() when the callback saw it


class MembershipWatcher:
    """Watches `rtt/<run>/alive/**`. The zenoh callback only enqueues; `poll()`/`alive()`
    apply events on the caller's thread. `history=True` reports tokens that existed before
    the watcher was declared, so a late joiner sees everyone."""

    def __init__(self, session: zenoh.Session, run: str, role: str | None = None):
        self.run = keys.check_run(run)
        self._events: queue.Queue = queue.Queue()
        self._members: set[tuple[str, str]] = set()
        self._lock = threading.Lock()
        expr = f"{keys.prefix(run)}/alive/{role}/*" if role else keys.alive_expr(run)
        self._sub = session.liveliness().declare_subscriber(expr, self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            _, role, ident = keys.parse_alive(str(sample.key_expr))
        except ValueError:
            return
        kind = LEAVE if sample.kind == zenoh.SampleKind.DELETE else JOIN
        self._events.put(MemberEvent(kind, role, ident, time.monotonic()))

    def poll(self) -> list[MemberEvent]:
        """Apply and return the events that arrived since the last call."""
        out = []
        while True:
            try:
                ev = self._events.get_nowait()
            except queue.Empty:
                break
            with self._lock:
                if ev.kind == JOIN:
                    self._members.add((ev.role, ev.ident))
                else:
                    self._members.discard((ev.role, ev.ident))
            out.append(ev)
        return out

    def alive(self) -> set[tuple[str, str]]:
        """Current (role, id) pairs."""
        self.poll()
        with self._lock:
            return set(self._members)

    def alive_ids(self, role: str) -> set[int]:
        return {int(i) for r, i in self.alive() if r == role and i.isdigit()}

    def wait_event(self, timeout: float) -> MemberEvent | None:
        """Block until one event arrives (applied before return) or `timeout` s pass."""
        try:
            ev = self._events.get(timeout=timeout)
        except queue.Empty:
            return None
        with self._lock:
            if ev.kind == JOIN:
                self._members.add((ev.role, ev.ident))
            else:
                self._members.discard((ev.role, ev.ident))
        return ev

    def wait_for(self, predicate, timeout: float) -> bool:
        """Wait until `predicate(alive_set)` holds; False on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate(self.alive()):
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.wait_event(left)

    def close(self) -> None:
        self._sub.undeclare()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
