"""The link gate: one robot's radio. All of its team traffic (robot/**, group/** keys) passes
through it in both directions; world keys never do (they are physics, not radio).

Comm-zone jamming (`set_jammed`, driven by the world's RobotStatus) and injected faults
(`cut`, `drop`, `delay`, or `schedule(parse_fault(spec))`) act here, so a simulated jam and
an injected cut are the same mechanism. Time is injected (`now`), so the gate works in
lockstep sim time and in wall time alike; nothing runs in the background: the owner calls
`poll()` to release delayed messages.

Its size (about 410 lines): `LinkGate` and `LockstepRadio` are one radio model for the
two clocks, kept side by side so that they cannot drift apart.
"""

from __future__ import annotations

import heapq
import math
import random
import re
import threading
import time
from collections.abc import Collection
from dataclasses import dataclass
from typing import Callable

from . import keys

OUT = "out"
IN = "in"

PASS = "pass"
DROP = "drop"
HOLD = "hold"


# ---------------------------------------------------------------- fault language

@dataclass(frozen=True)
class Fault:
    """One `--fault` spec. Times are seconds on the run's clock (sim time for `--clock sim`).

    kind: "kill" | "freeze" | "cut" | "drop" | "delay" | "partition"; target: "leader" or
    "robot<N>" (robot = N), or for a partition its sides ("0,1|2,3").
    duration None means until the end of the run. value: drop fraction, or delay in s.
    """

    kind: str
    target: str
    robot: int | None
    at: float
    duration: float | None = None
    value: float | None = None
    spec: str = ""
    sides: tuple[frozenset[int], ...] = ()  # partition: robots that still hear each other

    @property
    def until(self) -> float | None:
        return None if self.duration is None else self.at + self.duration


_UNITS = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0, "": 1.0}
_TIME_RE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(us|ms|s|m)?\s*$")
_FAULT_RE = re.compile(
    r"^(?P<kind>[a-z]+):(?P<target>[A-Za-z0-9_]+)(?:=(?P<value>[^@]+))?@(?P<at>[^+]+)(?:\+(?P<dur>.+))?$"
)
_FAULT_HELP = (
    "fault specs: kill:leader@T, kill:robotN@T, freeze:leader@T+D, freeze:robotN@T+D, "
    "cut:robotN@T[+D], drop:robotN=F@T[+D] (0<=F<=1), delay:robotN=X@T[+D], "
    "partition:0,1|2,3@T[+D]; T, D, X are times like 3, 2.5s, 200ms"
)
_PARTITION_RE = re.compile(r"^partition:(?P<sides>[0-9,|]+)@(?P<at>[^+]+)(?:\+(?P<dur>.+))?$")


def _parse_partition(text: str) -> Fault:
    m = _PARTITION_RE.match(text)
    if not m:
        raise ValueError(f"bad fault spec {text!r}; {_FAULT_HELP}")
    try:
        sides = tuple(frozenset(int(x) for x in side.split(",")) for side in
                      m.group("sides").split("|"))
    except ValueError:
        raise ValueError(f"bad fault spec {text!r}: sides are robot ids like 0,1|2,3") from None
    members = [i for side in sides for i in side]
    if len(sides) < 2 or len(set(members)) != len(members):
        raise ValueError(f"bad fault spec {text!r}: a partition needs two or more disjoint sides")
    try:
        at = parse_duration(m.group("at"))
        duration = None if m.group("dur") is None else parse_duration(m.group("dur"))
    except ValueError as e:
        raise ValueError(f"bad fault spec {text!r}: {e}") from None
    if duration is not None and duration <= 0:
        raise ValueError(f"bad fault spec {text!r}: duration must be > 0")
    return Fault("partition", m.group("sides"), None, at, duration, None, text, sides)


def cannot_fire(fault: Fault, robots: Collection[int], run_s: float) -> str | None:
    """Why `fault` would never act on a run of these robots lasting `run_s` seconds, or
    None. A fault that silently never fired made an experiment look like a recovery."""
    where = fault.spec or fault.kind
    if fault.robot is not None and fault.robot not in robots:
        return (f"{where}: the scenario has no robot {fault.robot} "
                f"(robots {', '.join(map(str, sorted(robots)))})")
    missing = sorted({i for side in fault.sides for i in side} - set(robots))
    if missing:
        return f"{where}: the scenario has no robot {', '.join(map(str, missing))}"
    if fault.at >= run_s:
        return f"{where}: starts at {fault.at:g} s, after the run's end ({run_s:g} s)"
    return None


def parse_duration(text: str) -> float:
    """'200ms' → 0.2, '1.5s' → 1.5, '3' → 3.0 (seconds by default)."""
    m = _TIME_RE.match(str(text))
    if not m:
        raise ValueError(f"bad time {text!r}: expected a number with optional unit us|ms|s|m")
    value = float(m.group(1)) * _UNITS[m.group(2) or ""]
    if not math.isfinite(value):
        raise ValueError(f"bad time {text!r}")
    return value


def parse_fault(spec: str) -> Fault:
    """Parse one fault spec of the DESIGN.md fault language; ValueError says what is wrong."""
    text = str(spec).strip()
    if text.startswith("partition:"):
        return _parse_partition(text)
    m = _FAULT_RE.match(text)
    if not m:
        raise ValueError(f"bad fault spec {spec!r}; {_FAULT_HELP}")
    kind, target, value_s, at_s, dur_s = m.group("kind", "target", "value", "at", "dur")
    if kind not in ("kill", "freeze", "cut", "drop", "delay"):
        raise ValueError(f"bad fault spec {spec!r}: unknown kind {kind!r}; {_FAULT_HELP}")
    robot: int | None = None
    tm = re.fullmatch(r"robot(0|[1-9][0-9]*)", target)
    if tm:
        robot = int(tm.group(1))
    elif not (target == "leader" and kind in ("kill", "freeze")):
        allowed = "leader or robotN" if kind in ("kill", "freeze") else "robotN"
        raise ValueError(f"bad fault spec {spec!r}: target {target!r}, {kind} takes {allowed}")
    try:
        at = parse_duration(at_s)
        duration = None if dur_s is None else parse_duration(dur_s)
    except ValueError as e:
        raise ValueError(f"bad fault spec {spec!r}: {e}") from None
    if duration is not None and duration <= 0:
        raise ValueError(f"bad fault spec {spec!r}: duration must be > 0")
    value: float | None = None
    if kind == "kill":
        if value_s is not None or duration is not None:
            raise ValueError(f"bad fault spec {spec!r}: kill takes no value or duration ({_FAULT_HELP})")
    elif kind == "freeze":
        if value_s is not None or duration is None:
            raise ValueError(f"bad fault spec {spec!r}: freeze takes a duration and no value "
                             f"({_FAULT_HELP})")
    elif kind == "cut":
        if value_s is not None:
            raise ValueError(f"bad fault spec {spec!r}: cut takes no value ({_FAULT_HELP})")
    elif value_s is None:
        raise ValueError(f"bad fault spec {spec!r}: {kind} needs =VALUE ({_FAULT_HELP})")
    elif kind == "drop":
        try:
            value = float(value_s)
        except ValueError:
            raise ValueError(f"bad fault spec {spec!r}: drop fraction {value_s!r} is not a number") from None
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"bad fault spec {spec!r}: drop fraction must lie in [0, 1]")
    else:
        try:
            value = parse_duration(value_s)
        except ValueError as e:
            raise ValueError(f"bad fault spec {spec!r}: delay {e}") from None
    return Fault(kind, target, robot, at, duration, value, text)


# ---------------------------------------------------------------- the gate

@dataclass
class _Window:
    kind: str  # cut | drop | delay | partition
    start: float
    end: float  # math.inf: open-ended
    value: float = 0.0
    side: frozenset[int] = frozenset()  # partition: the robots still heard

    def active(self, now: float) -> bool:
        return self.start <= now < self.end


class LinkGate:
    def __init__(self, now: Callable[[], float] = time.monotonic, seed: int = 0, name: str = "",
                 robot: int | None = None):
        self.now = now
        self.name = name
        self.robot = robot  # whose radio this is: a partition keeps only its own side
        self._windows: list[_Window] = []
        self._jammed = False
        # One stream per direction: drops going out do not shift which incoming ones drop.
        self._rng = {OUT: random.Random(f"{seed}/{name}/out"), IN: random.Random(f"{seed}/{name}/in")}
        self._held: list[tuple[float, int, str, str, bytes]] = []
        self._last_release = {OUT: -math.inf, IN: -math.inf}
        self._order = 0
        self._lock = threading.Lock()
        self.stats = {f"{d}_{v}": 0 for d in (OUT, IN) for v in (PASS, DROP, HOLD)}

    # -- impairments
    def _add(self, kind: str, value: float, until: float | None, start: float | None) -> None:
        start = self.now() if start is None else float(start)
        end = math.inf if until is None else float(until)
        with self._lock:
            self._windows.append(_Window(kind, start, end, value))

    def cut(self, until: float | None = None, start: float | None = None) -> None:
        """No team traffic in or out from `start` (default now) until `until` (default: restore)."""
        self._add("cut", 0.0, until, start)

    def restore(self) -> None:
        """End every cut that has begun; scheduled future cuts stay."""
        t = self.now()
        with self._lock:
            self._windows = [w for w in self._windows if not (w.kind == "cut" and w.start <= t)]

    def drop(self, fraction: float, until: float | None = None, start: float | None = None) -> None:
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"drop fraction must lie in [0, 1], got {fraction}")
        self._add("drop", float(fraction), until, start)

    def delay(self, seconds: float, until: float | None = None, start: float | None = None) -> None:
        if not seconds >= 0.0:
            raise ValueError(f"delay must be >= 0 s, got {seconds}")
        self._add("delay", float(seconds), until, start)

    def clear(self) -> None:
        """Remove every injected impairment (not jamming, not messages already held)."""
        with self._lock:
            self._windows.clear()

    def schedule(self, fault: Fault) -> None:
        """Turn a cut/drop/delay fault into a window [at, at + duration) on this gate."""
        if fault.kind == "cut":
            self.cut(until=fault.until, start=fault.at)
        elif fault.kind == "drop":
            self.drop(fault.value, until=fault.until, start=fault.at)
        elif fault.kind == "delay":
            self.delay(fault.value, until=fault.until, start=fault.at)
        elif fault.kind == "partition":
            side = next((s for s in fault.sides if self.robot in s), frozenset())
            end = math.inf if fault.until is None else fault.until
            with self._lock:
                self._windows.append(_Window("partition", fault.at, end, 0.0, side))
        else:
            raise ValueError(f"{fault.kind} faults are executed by the launcher, not a gate")

    def set_jammed(self, jammed: bool) -> None:
        """Comm-zone jamming, as decided by the world."""
        self._jammed = bool(jammed)

    @property
    def jammed(self) -> bool:
        return self._jammed

    # -- state at a time
    def _prune(self, t: float) -> None:
        self._windows = [w for w in self._windows if w.end > t]

    def _state(self, t: float) -> tuple[bool, float, float]:
        """(cut, drop probability, delay s) at time t; caller holds the lock."""
        self._prune(t)
        cut = self._jammed
        keep = 1.0
        delay = 0.0
        for w in self._windows:
            if not w.active(t):
                continue
            if w.kind == "cut":
                cut = True
            elif w.kind == "drop":
                keep *= 1.0 - w.value
            elif w.kind == "delay":
                delay = max(delay, w.value)
        return cut, 1.0 - keep, delay

    def _side(self, t: float) -> frozenset[int] | None:
        """The robots this one can hear under an active partition, else None."""
        for w in self._windows:
            if w.kind == "partition" and w.active(t):
                return w.side
        return None

    def link_up(self) -> bool:
        with self._lock:
            return not self._state(self.now())[0]

    # -- decisions
    def _decide(self, direction: str, key: str) -> tuple[str, float]:
        if not keys.is_team(key):
            return PASS, 0.0
        t = self.now()
        cut, p_drop, delay = self._state(t)
        if cut:
            return DROP, 0.0
        side = self._side(t)
        if side is not None and direction == IN and keys.sender_id(key) not in side:
            return DROP, 0.0
        if p_drop > 0.0 and self._rng[direction].random() < p_drop:
            return DROP, 0.0
        # Keep FIFO order behind held messages even after the delay ends, so a receiver's
        # per-key sequence check never sees a later message overtake an earlier one.
        if delay > 0.0 or self._last_release[direction] > t:
            return HOLD, max(t + delay, self._last_release[direction])
        return PASS, 0.0

    def allow_out(self, key: str) -> bool:
        """Pass/drop decision for an outgoing message (consumes one random draw under drop)."""
        with self._lock:
            return self._decide(OUT, str(key))[0] != DROP

    def allow_in(self, key: str) -> bool:
        """Pass/drop for an incoming message (a delay counts as a pass)."""
        with self._lock:
            return self._decide(IN, str(key))[0] != DROP

    def admit(self, direction: str, key: str, payload: bytes) -> str:
        """PASS: deliver now. DROP: gone. HOLD: kept; `poll()` returns it when due."""
        if direction not in (OUT, IN):
            raise ValueError(f"direction must be {OUT!r} or {IN!r}")
        key = str(key)
        with self._lock:
            verdict, release = self._decide(direction, key)
            if verdict == HOLD:
                self._order += 1
                heapq.heappush(self._held, (release, self._order, direction, key, payload))
                self._last_release[direction] = release
            self.stats[f"{direction}_{verdict}"] += 1
        return verdict

    def poll(self) -> list[tuple[str, str, bytes]]:
        """Held messages now due, oldest first, as (direction, key, payload). A message that
        comes due while the link is cut is dropped."""
        out = []
        with self._lock:
            t = self.now()
            while self._held and self._held[0][0] <= t:
                _, _, direction, key, payload = heapq.heappop(self._held)
                if self._state(t)[0]:
                    self.stats[f"{direction}_{DROP}"] += 1
                    continue
                out.append((direction, key, payload))
        return out

    def next_release(self) -> float | None:
        with self._lock:
            return self._held[0][0] if self._held else None

    @property
    def pending(self) -> int:
        return len(self._held)


# ---------------------------------------------------------------- lockstep radio

_MASK64 = (1 << 64) - 1
# Each kind's stream of drop draws, by its place here. Frozen, so a seeded run drops the
# same messages build after build: "pose", a kind no longer sent, keeps its slot.
_DRAW_KINDS = ("truth", "status", "tick", "control", "fault", "meas", "pose", "health",
               "rejoin", "plan", "estimate", "report")


def _unit(*parts: int) -> float:
    """A uniform draw in [0, 1) that is a pure function of `parts` (splitmix64 folded over
    them): the same for every process, run and arrival order."""
    h = 0x9E3779B97F4A7C15
    for p in parts:
        h = (h ^ (int(p) & _MASK64)) * 0xBF58476D1CE4E5B9 & _MASK64
        h ^= h >> 31
        h = h * 0x94D049BB133111EB & _MASK64
        h ^= h >> 29
    return (h >> 11) / float(1 << 53)


class LockstepRadio:
    """Lockstep: whether `sender`'s team message of step k gets through to `receiver`,
    decided by the receiver from the fault list alone, at the step's time.

    The wall-clock gate decides when a message passes it, so a lockstep run under `drop`
    depended on when its processes ran (a window's edge judged at "step time + elapsed"),
    and a message dropped at the sender was one its receivers waited the full lockstep
    patience for (3 s). Here every message is sent, and each receiver judges it: a cut of
    either end, a partition between them, or a drop draw of either end (the sender's draw is
    per message, not per receiver: one lost publication is lost to all). A receiver that
    holds a message it judged dropped knows at once not to wait for it."""

    def __init__(self, faults: Collection[Fault], seed: int):
        self.seed = int(seed)
        self._faults = [f for f in faults if f.kind in ("cut", "drop", "partition")]

    def _active(self, f: Fault, t: float) -> bool:
        return f.at <= t + 1e-9 and (f.until is None or t < f.until - 1e-9)

    def passes(self, sender: int, receiver: int, kind: str, step: int, t: float) -> bool:
        kind_no = _DRAW_KINDS.index(kind)
        for f in self._faults:
            if not self._active(f, t):
                continue
            if f.kind == "cut" and f.robot in (sender, receiver):
                return False
            if f.kind == "partition" and not any(sender in s and receiver in s for s in f.sides):
                return False
            if f.kind == "drop":
                if f.robot == sender and _unit(self.seed, 1, sender, kind_no, step) < f.value:
                    return False
                if f.robot == receiver and _unit(self.seed, 2, receiver, sender, kind_no,
                                                 step) < f.value:
                    return False
        return True
