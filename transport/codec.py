"""msgpack codec with validation. Nothing that arrives from the network reaches the caller
unless it is a well-formed message of the kind its key names, from the sender its key names,
with finite, plausible numbers and a fresh sequence number.

Wire form: a msgpack map `{"type": KIND, "v": 1, "src": ..., "seq": ..., "t": ..., <fields>}`;
ZoneInfo is a nested map; `Plan.commands` is a map with int keys.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, fields
from typing import Any, Callable, Iterable

import msgpack

from . import keys
from .messages import (
    COMMANDS,
    EVENT_KINDS,
    MESSAGE_TYPES,
    MODES,
    SCHEMA_VERSION,
    ZONE_KINDS,
    EventInfo,
    Header,
    ZoneInfo,
)

log = logging.getLogger("transport.codec")

# Rejection reasons (the keys of RejectCounter.counts).
UNDECODABLE = "undecodable"  # not msgpack, or not a map
BAD_KEY = "bad_key"  # the key is outside the key space or of another run
KIND_MISMATCH = "kind_mismatch"  # payload "type" is not the kind the key carries
VERSION = "version"
MISSING_FIELD = "missing_field"
UNKNOWN_FIELD = "unknown_field"
BAD_TYPE = "bad_type"
NON_FINITE = "non_finite"
OUT_OF_RANGE = "out_of_range"
BAD_COVARIANCE = "bad_covariance"
OVERSIZE = "oversize"
STALE_TERM = "stale_term"  # a plan or estimate of an older term than the receiver's (election)
SPOOFED = "spoofed_sender"
REPLAY = "replay"
REASONS = (
    UNDECODABLE, BAD_KEY, KIND_MISMATCH, VERSION, MISSING_FIELD, UNKNOWN_FIELD, BAD_TYPE,
    NON_FINITE, OUT_OF_RANGE, BAD_COVARIANCE, OVERSIZE, SPOOFED, REPLAY,
)


class Rejected(Exception):
    def __init__(self, reason: str, detail: str = "", key: str = ""):
        super().__init__(f"{reason}: {detail}" + (f" [{key}]" if key else ""))
        self.reason = reason
        self.detail = detail
        self.key = key


@dataclass(frozen=True)
class Limits:
    position: float = 1e4  # |x|, |y| of any position or zone mean, m
    speed: float = 1e3  # |u| component of any command, m/s
    targets: int = 1024  # rows of positions / means / covs; target index bound
    members: int = 256  # members/view length; robot id bound
    readings: int = 1024
    zones: int = 256  # zones per message; zone index bound
    bearing_tol: float = 1e-6  # rad beyond π still accepted (float round-off of wrapping)
    payload_bytes: int = 1 << 20
    max_int: int = (1 << 63) - 1  # step, seq, term, plan age
    max_time: float = 1e12  # t, s (wall-clock epochs fit)
    text: int = 256  # characters of free text
    solve_ms: float = 1e7


DEFAULT_LIMITS = Limits()


# ---------------------------------------------------------------- field checkers
# Each checker takes (value, limits, path) and returns the normalised value or raises.

def _reject(reason: str, path: str, what: str):
    raise Rejected(reason, f"{path}: {what}")


def _int(value, lim: Limits, path: str, lo: int = 0, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _reject(BAD_TYPE, path, f"expected int, got {type(value).__name__}")
    top = lim.max_int if hi is None else hi
    if value < lo or value > top:
        _reject(OUT_OF_RANGE, path, f"{value} not in [{lo}, {top}]")
    return value


def _float(value, lim: Limits, path: str, bound: float | None = None, lo: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _reject(BAD_TYPE, path, f"expected number, got {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        _reject(NON_FINITE, path, repr(x))
    if bound is not None and abs(x) > bound:
        _reject(OUT_OF_RANGE, path, f"|{x}| > {bound}")
    if lo is not None and x < lo:
        _reject(OUT_OF_RANGE, path, f"{x} < {lo}")
    return x


def _bool(value, lim: Limits, path: str) -> bool:
    if not isinstance(value, bool):
        _reject(BAD_TYPE, path, f"expected bool, got {type(value).__name__}")
    return value


def _str(value, lim: Limits, path: str) -> str:
    if not isinstance(value, str):
        _reject(BAD_TYPE, path, f"expected str, got {type(value).__name__}")
    if len(value) > lim.text:
        _reject(OVERSIZE, path, f"{len(value)} chars > {lim.text}")
    return value


def _choice(options: tuple[str, ...]) -> Callable:
    def check(value, lim: Limits, path: str) -> str:
        if not isinstance(value, str):
            _reject(BAD_TYPE, path, f"expected str, got {type(value).__name__}")
        if value not in options:
            _reject(OUT_OF_RANGE, path, f"{value[:40]!r} not in {options}")
        return value

    return check


def _list(value, path: str, limit: int, exact: int | None = None) -> list:
    if not isinstance(value, (list, tuple)):
        _reject(BAD_TYPE, path, f"expected list, got {type(value).__name__}")
    if exact is not None and len(value) != exact:
        _reject(BAD_TYPE, path, f"expected {exact} entries, got {len(value)}")
    if len(value) > limit:
        _reject(OVERSIZE, path, f"{len(value)} entries > {limit}")
    return list(value)


def _vec2(bound_attr: str) -> Callable:
    def check(value, lim: Limits, path: str) -> list[float]:
        v = _list(value, path, 2, exact=2)
        bound = getattr(lim, bound_attr)
        return [_float(v[0], lim, f"{path}[0]", bound), _float(v[1], lim, f"{path}[1]", bound)]

    return check


_position = _vec2("position")
_velocity = _vec2("speed")


def _robot(value, lim: Limits, path: str) -> int:
    return _int(value, lim, path, 0, lim.members - 1)


def _step(value, lim: Limits, path: str) -> int:
    return _int(value, lim, path)


def _ids(value, lim: Limits, path: str) -> list[int]:
    items = _list(value, path, lim.members)
    out = [_robot(x, lim, f"{path}[{i}]") for i, x in enumerate(items)]
    if len(set(out)) != len(out):
        _reject(OUT_OF_RANGE, path, "duplicate ids")
    return out


def _points(value, lim: Limits, path: str) -> list[list[float]]:
    rows = _list(value, path, lim.targets)
    return [_position(r, lim, f"{path}[{i}]") for i, r in enumerate(rows)]


def _covs(value, lim: Limits, path: str) -> list[list[float]]:
    rows = _list(value, path, lim.targets)
    out = []
    for i, r in enumerate(rows):
        p = _list(r, f"{path}[{i}]", 3, exact=3)
        p11, p12, p22 = (_float(x, lim, f"{path}[{i}][{j}]") for j, x in enumerate(p))
        # Symmetric by construction (P12 sent once); positive definite via Sylvester.
        if not (p11 > 0.0 and p22 > 0.0 and p11 * p22 - p12 * p12 > 0.0):
            _reject(BAD_COVARIANCE, f"{path}[{i}]", f"not positive definite: {[p11, p12, p22]}")
        out.append([p11, p12, p22])
    return out


def _readings(value, lim: Limits, path: str) -> list[tuple[int, float, float]]:
    rows = _list(value, path, lim.readings)
    out = []
    for i, r in enumerate(rows):
        p = _list(r, f"{path}[{i}]", 3, exact=3)
        target = _int(p[0], lim, f"{path}[{i}].target", 0, lim.targets - 1)
        rng = _float(p[1], lim, f"{path}[{i}].range", 4.0 * lim.position, lo=0.0)
        brg = _float(p[2], lim, f"{path}[{i}].bearing", math.pi + lim.bearing_tol)
        out.append((target, rng, brg))
    return out


_ZONE_FIELDS = ("kind", "index", "mean", "cov", "param")


def _zone(value, lim: Limits, path: str) -> ZoneInfo:
    if not isinstance(value, dict):
        _reject(BAD_TYPE, path, f"expected map, got {type(value).__name__}")
    _check_names(value, _ZONE_FIELDS, path)
    cov = _vec2("position")(value["cov"], lim, f"{path}.cov")
    if cov[0] <= 0.0 or cov[1] <= 0.0:
        _reject(BAD_COVARIANCE, f"{path}.cov", f"variances must be > 0: {cov}")
    return ZoneInfo(
        kind=_choice(ZONE_KINDS)(value["kind"], lim, f"{path}.kind"),
        index=_int(value["index"], lim, f"{path}.index", 0, lim.zones - 1),
        mean=_position(value["mean"], lim, f"{path}.mean"),
        cov=cov,
        param=_float(value["param"], lim, f"{path}.param", lim.position, lo=0.0),
    )


def _zones(value, lim: Limits, path: str) -> list[ZoneInfo]:
    rows = _list(value, path, lim.zones)
    return [_zone(z, lim, f"{path}[{i}]") for i, z in enumerate(rows)]


def _groups(value, lim: Limits, path: str) -> list[list[int]]:
    rows = _list(value, path, lim.members)
    out = [_ids(r, lim, f"{path}[{i}]") for i, r in enumerate(rows)]
    flat = [x for r in out for x in r]
    if len(set(flat)) != len(flat):
        _reject(OUT_OF_RANGE, path, "a robot in two groups")
    return out


def _tag(value, lim: Limits, path: str) -> list[int]:
    p = _list(value, path, 2, exact=2)
    return [_int(p[0], lim, f"{path}[0]", -1, lim.members - 1), _int(p[1], lim, f"{path}[1]")]


def _tags(value, lim: Limits, path: str) -> list[list[int]]:
    rows = _list(value, path, lim.members + 1)
    return [_tag(r, lim, f"{path}[{i}]") for i, r in enumerate(rows)]


def _state_step(value, lim: Limits, path: str) -> int:
    return _int(value, lim, path, -1)


def _leader(value, lim: Limits, path: str) -> int:
    return _int(value, lim, path, -1, lim.members - 1)


_EVENT_FIELDS = ("kind", "robot", "step", "zone", "value")


def _event(value, lim: Limits, path: str) -> EventInfo:
    if not isinstance(value, dict):
        _reject(BAD_TYPE, path, f"expected map, got {type(value).__name__}")
    _check_names(value, _EVENT_FIELDS, path)
    zone = _str(value["zone"], lim, f"{path}.zone")
    if len(zone) > 32:
        _reject(OUT_OF_RANGE, f"{path}.zone", "longer than 32 characters")
    return EventInfo(kind=_choice(EVENT_KINDS)(value["kind"], lim, f"{path}.kind"),
                     robot=_robot(value["robot"], lim, f"{path}.robot"),
                     step=_step(value["step"], lim, f"{path}.step"), zone=zone,
                     value=_int(value["value"], lim, f"{path}.value", -1))


def _events(value, lim: Limits, path: str) -> list[EventInfo]:
    rows = _list(value, path, lim.zones)
    return [_event(e, lim, f"{path}[{i}]") for i, e in enumerate(rows)]


def _commands(value, lim: Limits, path: str) -> dict[int, list[float]]:
    if not isinstance(value, dict):
        _reject(BAD_TYPE, path, f"expected map, got {type(value).__name__}")
    if len(value) > lim.members:
        _reject(OVERSIZE, path, f"{len(value)} entries > {lim.members}")
    return {_robot(k, lim, f"{path} key"): _velocity(v, lim, f"{path}[{k}]") for k, v in value.items()}


def _time(value, lim: Limits, path: str) -> float:
    return _float(value, lim, path, lim.max_time, lo=0.0)


def _nonneg_float(bound_attr: str) -> Callable:
    def check(value, lim: Limits, path: str) -> float:
        return _float(value, lim, path, getattr(lim, bound_attr), lo=0.0)

    return check


_HEADER = {"v": None, "src": _str, "seq": _step, "t": _time}

_SCHEMAS: dict[str, dict[str, Callable]] = {
    "tick": {"step": _step, "groups": _groups},
    "truth": {"step": _step, "positions": _points},
    "status": {
        "robot": _robot, "step": _step, "sensing_attacked": _bool, "comm_jammed": _bool,
        "link_up": _bool, "revealed": _zones,
    },
    "control": {"command": _choice(COMMANDS), "reason": _str},
    "pose": {
        "robot": _robot, "step": _step, "position": _position, "command": _velocity,
        "mode": _choice(MODES),
    },
    "meas": {
        "robot": _robot, "step": _step, "position": _position, "sensing_ok": _bool,
        "readings": _readings, "zones": _zones, "term": _step, "state_step": _state_step,
        "rejoin": _bool,
    },
    "health": {
        "robot": _robot, "step": _step, "mode": _choice(MODES), "plan_age_steps": _step,
        "view": _ids, "term": _step, "ready": _bool,
    },
    "rejoin": {
        "robot": _robot, "step": _step, "means": _points, "covs": _covs, "zones": _zones,
        "term": _step, "tag": _tag,
    },
    "plan": {
        "term": _step, "step": _step, "members": _ids, "commands": _commands,
        "solve_ms": _nonneg_float("solve_ms"), "ok": _bool,
    },
    "estimate": {
        "term": _step, "step": _step, "members": _ids, "means": _points, "covs": _covs,
        "zones": _zones, "tag": _tag, "includes": _tags,
    },
    "report": {
        "robot": _robot, "step": _step, "mode": _choice(MODES), "leader": _leader,
        "term": _step, "members": _ids, "means": _points, "covs": _covs,
        "solve_ms": _nonneg_float("solve_ms"), "plan_age_steps": _step,
        "position": _position, "command": _velocity, "events": _events, "rejected": _step,
    },
}

# The dataclasses and the schemas must name the same fields; fail at import if they drift.
for _kind, _cls in MESSAGE_TYPES.items():
    _names = {f.name for f in fields(_cls)}
    assert _names == set(_HEADER) | set(_SCHEMAS[_kind]), (_kind, _names)


def _check_names(data: dict, expected: Iterable[str], path: str, extra: Iterable[str] = ()) -> None:
    names = set(expected)
    allowed = names | set(extra)
    for k in data:
        if k not in allowed:
            _reject(UNKNOWN_FIELD, path, f"{str(k)[:40]!r}")
    for k in names:
        if k not in data:
            _reject(MISSING_FIELD, path, repr(k))


def _cross_checks(kind: str, out: dict, path: str) -> None:
    if kind == "meas" and not out["sensing_ok"] and out["readings"]:
        _reject(OUT_OF_RANGE, f"{path}.readings", "readings while sensing_ok is false")
    if kind == "plan":
        stray = set(out["commands"]) - set(out["members"])
        if stray:
            _reject(OUT_OF_RANGE, f"{path}.commands", f"commands for non-members {sorted(stray)}")
    if kind in ("estimate", "rejoin", "report") and len(out["means"]) != len(out["covs"]):
        _reject(BAD_TYPE, path, f"{len(out['means'])} means but {len(out['covs'])} covs")


# ---------------------------------------------------------------- encode / decode

def _plain(value: Any) -> Any:
    """Numpy arrays and scalars, tuples and ZoneInfo → msgpack-native values."""
    if isinstance(value, ZoneInfo):
        return {name: _plain(getattr(value, name)) for name in _ZONE_FIELDS}
    if isinstance(value, EventInfo):
        return {name: _plain(getattr(value, name)) for name in _EVENT_FIELDS}
    if isinstance(value, dict):
        return {int(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    tolist = getattr(value, "tolist", None)  # numpy arrays and numpy scalars
    if tolist is not None:
        return _plain(tolist())
    raise TypeError(f"cannot encode {type(value).__name__}")


def to_dict(msg: Header) -> dict:
    data = {"type": msg.KIND}
    for f in fields(msg):
        data[f.name] = _plain(getattr(msg, f.name))
    return data


def encode(msg: Header) -> bytes:
    """Message → msgpack bytes. Does not validate: a sender checks with `validate(msg)`."""
    if type(msg).KIND not in MESSAGE_TYPES:
        raise TypeError(f"not a message: {type(msg).__name__}")
    return msgpack.packb(to_dict(msg), use_bin_type=True)


def from_dict(kind: str, data: Any, limits: Limits = DEFAULT_LIMITS, path: str = "") -> Header:
    """Validate a decoded map as a message of `kind`; raise Rejected."""
    path = path or kind
    if not isinstance(data, dict):
        _reject(UNDECODABLE, path, f"payload is {type(data).__name__}, not a map")
    got = data.get("type")
    if got != kind:
        _reject(KIND_MISMATCH, path, f"payload type {str(got)[:40]!r} on a {kind!r} key")
    # Version first: a v2 message may legitimately have fields v1 does not know.
    if "v" not in data:
        _reject(MISSING_FIELD, path, "'v'")
    v = data["v"]
    if isinstance(v, bool) or not isinstance(v, int) or v != SCHEMA_VERSION:
        _reject(VERSION, path, f"v={str(v)[:20]} (this build speaks {SCHEMA_VERSION})")
    schema = _SCHEMAS[kind]
    _check_names(data, list(_HEADER) + list(schema), path, extra=("type",))
    out: dict[str, Any] = {"v": v}
    for name, check in _HEADER.items():
        if check is not None:
            out[name] = check(data[name], limits, f"{path}.{name}")
    for name, check in schema.items():
        out[name] = check(data[name], limits, f"{path}.{name}")
    _cross_checks(kind, out, path)
    return MESSAGE_TYPES[kind](**out)


def _unpack(payload: bytes, limits: Limits) -> Any:
    if len(payload) > limits.payload_bytes:
        raise Rejected(OVERSIZE, f"{len(payload)} bytes > {limits.payload_bytes}")
    # Container caps stop a hostile payload from allocating before the field checks run.
    cap = max(limits.targets, limits.readings, limits.members, limits.zones) + 1
    try:
        return msgpack.unpackb(
            payload, raw=False, strict_map_key=False, use_list=True,
            max_array_len=cap, max_map_len=max(cap, 64), max_str_len=4 * limits.text,
            max_bin_len=0, max_ext_len=0,
        )
    except ValueError as e:
        if "exceeds max" in str(e):
            raise Rejected(OVERSIZE, str(e)[:120]) from None
        raise Rejected(UNDECODABLE, f"{type(e).__name__}: {str(e)[:120]}") from None
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise Rejected(UNDECODABLE, f"{type(e).__name__}: {str(e)[:120]}") from None


def decode(key: str, payload: bytes, limits: Limits = DEFAULT_LIMITS, run: str | None = None) -> Header:
    """Bytes from `key` → message, checking everything but freshness (see `Decoder`)."""
    key = str(key)
    try:
        info = keys.parse(key)
    except ValueError as e:
        raise Rejected(BAD_KEY, str(e), key) from None
    if run is not None and info.run != run:
        raise Rejected(BAD_KEY, f"run {info.run!r}, expected {run!r}", key)
    try:
        msg = from_dict(info.kind, _unpack(bytes(payload), limits), limits)
    except Rejected as r:
        raise Rejected(r.reason, r.detail, key) from None
    if msg.src != info.sender:
        raise Rejected(SPOOFED, f"src {msg.src[:40]!r} on a key of {info.sender!r}", key)
    subject = getattr(msg, "robot", None)
    if info.subject is not None and subject is not None and subject != info.subject:
        raise Rejected(SPOOFED, f"robot {subject} on a key of robot {info.subject}", key)
    return msg


def validate(msg: Header, limits: Limits = DEFAULT_LIMITS) -> Header:
    """Run a message through the receiver's checks (sender side); returns the normalised copy."""
    return from_dict(msg.KIND, msgpack.unpackb(encode(msg), raw=False, strict_map_key=False), limits)


# ---------------------------------------------------------------- counting and freshness

class RejectCounter:
    """Counts rejections by reason; logs one line per rejection, at most one per reason per
    `log_interval` seconds (the rest are summarised in the next line)."""

    def __init__(self, log_interval: float = 1.0, logger: logging.Logger = log):
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._interval = log_interval
        self._last_log: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._log = logger

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def add(self, rejection: Rejected) -> None:
        reason = rejection.reason
        now = time.monotonic()
        with self._lock:
            self.counts[reason] = self.counts.get(reason, 0) + 1
            last = self._last_log.get(reason)
            if last is not None and now - last < self._interval:
                self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
                return
            self._last_log[reason] = now
            hidden = self._suppressed.pop(reason, 0)
        more = f" (+{hidden} more since last line)" if hidden else ""
        self._log.warning("rejected %s%s", rejection, more)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


class Decoder:
    """`decode` plus the replay check: per key, `seq` must strictly increase.

    Tracked per key rather than per sender so that one sender's messages on different keys
    (different priorities, a delayed key) may interleave without false rejections.
    """

    MAX_TRACKED = 8192

    def __init__(self, limits: Limits = DEFAULT_LIMITS, run: str | None = None,
                 counter: RejectCounter | None = None):
        self.limits = limits
        self.run = run
        self.counter = counter if counter is not None else RejectCounter()
        self._last_seq: OrderedDict[str, int] = OrderedDict()

    def decode(self, key: str, payload: bytes) -> Header:
        """Raises Rejected (already counted)."""
        try:
            msg = decode(key, payload, self.limits, self.run)
            key = str(key)
            last = self._last_seq.get(key)
            if last is not None and msg.seq <= last:
                raise Rejected(REPLAY, f"seq {msg.seq} <= last {last}", key)
        except Rejected as r:
            self.counter.add(r)
            raise
        self._last_seq[key] = msg.seq
        self._last_seq.move_to_end(key)
        if len(self._last_seq) > self.MAX_TRACKED:
            self._last_seq.popitem(last=False)
        return msg

    def try_decode(self, key: str, payload: bytes) -> Header | None:
        try:
            return self.decode(key, payload)
        except Rejected:
            return None

    def forget(self, sender_prefix: str) -> None:
        """Drop freshness state of keys containing `sender_prefix` (e.g. after a restart)."""
        for k in [k for k in self._last_seq if sender_prefix in k]:
            del self._last_seq[k]


class Inbox:
    """Drains a queue of raw `(key, payload)` pairs into valid messages."""

    def __init__(self, source, decoder: Decoder | None = None):
        self.source = source  # queue.Queue or collections.deque of (key, bytes)
        self.decoder = decoder if decoder is not None else Decoder()

    @property
    def rejected(self) -> int:
        return self.decoder.counter.total

    def _pop(self):
        src = self.source
        if hasattr(src, "get_nowait"):
            import queue

            try:
                return src.get_nowait()
            except queue.Empty:
                return None
        try:
            return src.popleft()
        except IndexError:
            return None

    def drain(self) -> list[tuple[str, Header]]:
        out = []
        while (item := self._pop()) is not None:
            key, payload = item
            msg = self.decoder.try_decode(key, payload)
            if msg is not None:
                out.append((str(key), msg))
        return out
