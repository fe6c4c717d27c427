"""msgpack codec with validation. Nothing that arrives from the network reaches the caller
unless it is a well-formed message of the kind its key names, from the sender its key names,
with finite, plausible numbers and a fresh sequence number.

The schema and its constraints are declared once, on the msgspec Structs of `messages`;
this module decodes with them (one pre-built msgspec decoder for the union of messages),
maps msgspec's errors onto the rejection reasons below, and adds what depends on the key
(kind, sender, robot id) and on history (replay).

Wire form: a msgpack map `{"type": KIND, <fields>, "v": 1, "src": ..., "seq": ..., "t": ...}`;
ZoneInfo is a nested map; `Plan.commands` is a map with int keys.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import math
import re
import threading
import time
from collections.abc import Collection
from typing import Any

import msgspec

from . import freshness, keys
from . import messages as _messages
from .messages import (DEFAULT_LIMITS, MESSAGE_TYPES, OPTIONAL_FIELDS, SCHEMA_VERSION, Header,
                       Limits)

log = logging.getLogger("transport.codec")

# Rejection reasons (the keys of RejectCounter.counts).
UNDECODABLE = "undecodable"  # not msgpack, or not a map
BAD_KEY = "bad_key"  # the key is outside the key space or of another run
KIND_MISMATCH = "kind_mismatch"  # payload "type" is not the kind the key carries
VERSION = "version"
MISSING_FIELD = "missing_field"
UNKNOWN_FIELD = "unknown_field"
BAD_TYPE = _messages.BAD_TYPE
NON_FINITE = _messages.NON_FINITE
OUT_OF_RANGE = _messages.OUT_OF_RANGE
BAD_COVARIANCE = _messages.BAD_COVARIANCE
OVERSIZE = "oversize"
STALE_TERM = "stale_term"  # a plan or estimate of an older term than the receiver's (election)
SPOOFED = "spoofed_sender"
REPLAY = freshness.REPLAY  # seq not above the last of its sender's incarnation on its key
SEQ_GAP = freshness.SEQ_GAP  # seq implausibly far above it (not adopted)
UNKNOWN_ROBOT = "unknown_robot"  # a key of a robot id the scenario lacks
FOREIGN_WORLD = freshness.FOREIGN_WORLD  # a world message of another incarnation than the run's
REASONS = (
    UNDECODABLE, BAD_KEY, KIND_MISMATCH, VERSION, MISSING_FIELD, UNKNOWN_FIELD, BAD_TYPE,
    NON_FINITE, OUT_OF_RANGE, BAD_COVARIANCE, OVERSIZE, SPOOFED, REPLAY, SEQ_GAP,
    UNKNOWN_ROBOT, FOREIGN_WORLD,
)

__all__ = [
    "REASONS", "Rejected", "Limits", "DEFAULT_LIMITS", "encode", "to_dict", "decode", "validate",
    "RejectCounter", "Decoder", "reason_of", "envelope_reason", "rejection_reason", "map_len",
    "enc_hook",
]


class Rejected(Exception):
    def __init__(self, reason: str, detail: str = "", key: str = ""):
        super().__init__(f"{reason}: {detail}" + (f" [{key}]" if key else ""))
        self.reason = reason
        self.detail = detail
        self.key = key


# ---------------------------------------------------------------- msgspec errors → reasons

_LENGTH = re.compile(r"Expected `(\w+)` of length (<=|>=)?\s*(\d+)")
_BOUND = re.compile(r"Expected `(?:int|float)` [<>]=? ")
_PATH = re.compile(r"\.(\w+)|\[(\d+)\]|\[\.\.\.\]")


def _non_finite(node: Any) -> bool:
    if isinstance(node, float):
        return not math.isfinite(node)
    if isinstance(node, dict):
        return any(map(_non_finite, node.values()))
    if isinstance(node, list):
        return any(map(_non_finite, node))
    return False


def _at(data: Any, path: str) -> Any:
    """The part of `data` a msgspec error path (`$.zones[0].mean[1]`) names; a dict value
    (`[...]`, msgspec does not name the key) stands for the whole dict."""
    node = data
    for m in _PATH.finditer(path):
        name, index = m.group(1), m.group(2)
        try:
            if name is not None:
                node = node[name]
            elif index is not None:
                node = node[int(index)]
            else:
                return node
        except (KeyError, IndexError, TypeError):
            return node
    return node


def reason_of(error: str, data: Any) -> str:
    """The rejection reason for a msgspec ValidationError's text; `data` is the payload
    decoded without a schema (to tell a NaN/±inf from an out-of-range number)."""
    head, _, where = error.partition(" - at `")
    prefix = head.split(":", 1)[0]
    if prefix in REASONS:  # raised by a __post_init__ check
        return prefix
    if head.startswith("Object missing required field"):
        return MISSING_FIELD
    if head.startswith("Object contains unknown field"):
        return UNKNOWN_FIELD
    if where.startswith("key` in") and head.startswith("Expected `str`"):
        return UNKNOWN_FIELD  # a field name that is not a string
    if head.startswith("Invalid enum value"):
        return OUT_OF_RANGE  # not one of the Literal choices
    if head.startswith("Invalid value"):
        return KIND_MISMATCH  # the union's tag
    m = _LENGTH.match(head)
    if m:
        kind, op, n = m.groups()
        # Vectors ([2], [3]) declare exact lengths; every container cap is far larger.
        if op == ">=" or op is None or (kind == "array" and int(n) <= 3):
            return BAD_TYPE
        return OVERSIZE
    if _BOUND.match(head):
        return NON_FINITE if _non_finite(_at(data, where)) else OUT_OF_RANGE
    if head.startswith("Expected `object`") and not where:
        return UNDECODABLE  # the payload is not a map
    return BAD_TYPE


def envelope_reason(data: Any, kind: str, version: int = SCHEMA_VERSION) -> str | None:
    """What the old codec checked first: a map, of the key's kind, of our version."""
    if not isinstance(data, dict):
        return UNDECODABLE
    if data.get("type") != kind:
        return KIND_MISMATCH
    if "v" not in data:
        return MISSING_FIELD
    v = data["v"]
    if isinstance(v, bool) or not isinstance(v, int) or v != version:
        return VERSION  # before field names: a v2 message may have fields v1 does not know
    return None


# ---------------------------------------------------------------- schemas

class _Schema:
    """One family of message types with its decoder: the public one (`messages`), or a
    copy of `messages` executed with other limits."""

    def __init__(self, module, limits: Limits):
        self.module = module
        self.limits = limits
        self.decoder = msgspec.msgpack.Decoder(module.Message)
        self.n_keys = {k: len(c.__struct_fields__) + 1 for k, c in module.MESSAGE_TYPES.items()}
        self.public = module is _messages


_DEFAULT = _Schema(_messages, DEFAULT_LIMITS)


@functools.lru_cache(maxsize=8)
def _schema(limits: Limits) -> _Schema:
    """The schema for `limits`. Constraints are declared on the types, so other limits need
    other types: `messages` executed again with `LIMITS` set (decoded messages are then
    rebuilt as the public types, see `_public`)."""
    if limits == DEFAULT_LIMITS:
        return _DEFAULT
    spec = importlib.util.find_spec(_messages.__name__)
    module = importlib.util.module_from_spec(spec)
    module.LIMITS = limits
    spec.loader.exec_module(module)
    return _Schema(module, limits)


def _public(value: Any) -> Any:
    """A message of a copied schema → the same message as the public types (unchecked)."""
    if isinstance(value, msgspec.Struct):
        cls = getattr(_messages, type(value).__name__)
        return cls(**{f: _public(getattr(value, f)) for f in value.__struct_fields__})
    if isinstance(value, list):
        return [_public(v) for v in value]
    return value


def map_len(payload: bytes) -> int | None:
    """Entries of the msgpack map `payload` starts with (None: not a map)."""
    if not payload:
        return None
    b = payload[0]
    if 0x80 <= b <= 0x8F:
        return b & 0x0F
    if b == 0xDE:
        return int.from_bytes(payload[1:3], "big")
    if b == 0xDF:
        return int.from_bytes(payload[1:5], "big")
    return None


def rejection_reason(kind: str, payload: bytes, error: str, version: int = SCHEMA_VERSION) -> str:
    """The reason a msgspec ValidationError (text `error`) on a `kind` payload stands for,
    the envelope (map, kind, version) first as the protocol orders it. Slow: rejects only."""
    try:
        data = msgspec.msgpack.decode(payload)
    except Exception:  # noqa: BLE001 - anything msgpack cannot read is undecodable
        return UNDECODABLE
    return envelope_reason(data, kind, version) or reason_of(error, data)


def _decode(kind: str, payload: bytes, limits: Limits) -> Header:
    """Payload of a `kind` key → message; raise Rejected (without the key)."""
    if len(payload) > limits.payload_bytes:
        raise Rejected(OVERSIZE, f"{len(payload)} bytes > {limits.payload_bytes}")
    schema = _DEFAULT if limits is DEFAULT_LIMITS else _schema(limits)
    try:
        msg = schema.module.decode_strict(schema.decoder, payload)
    except msgspec.ValidationError as e:  # (a subclass of DecodeError)
        raise Rejected(rejection_reason(kind, payload, str(e)), f"{kind}: {str(e)[:200]}") from None
    except msgspec.DecodeError as e:
        raise Rejected(UNDECODABLE, str(e)[:120]) from None
    if msg.KIND != kind:
        raise Rejected(KIND_MISMATCH, f"payload type {msg.KIND!r} on a {kind!r} key")
    if map_len(payload) != schema.n_keys[kind]:
        # Fields with a default decode without being sent; the old codec required every
        # field (and `v` before anything else). Only a short (or duplicated) map gets here.
        data = msgspec.msgpack.decode(payload)
        reason = envelope_reason(data, kind)
        if reason is not None:
            raise Rejected(reason, f"{kind}: bad envelope")
        missing = [f for f in type(msg).__struct_encode_fields__
                   if f not in data and f not in OPTIONAL_FIELDS.get(kind, ())]
        if missing:
            raise Rejected(MISSING_FIELD, f"{kind}: {missing}")
    return msg if schema.public else _public(msg)


# ---------------------------------------------------------------- encode / decode

def enc_hook(value: Any) -> Any:
    tolist = getattr(value, "tolist", None)  # numpy arrays and numpy scalars
    if tolist is not None:
        return tolist()
    raise NotImplementedError(f"cannot encode {type(value).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=enc_hook)
_MESSAGE_CLASSES = frozenset(MESSAGE_TYPES.values())


def to_dict(msg: Header) -> dict:
    """The message as the map it travels as (`type` included), plain Python values."""
    return msgspec.to_builtins(msg, enc_hook=enc_hook)


def encode(msg: Header) -> bytes:
    """Message → msgpack bytes. Does not validate: a sender checks with `validate(msg)`."""
    if type(msg) not in _MESSAGE_CLASSES:
        raise TypeError(f"not a message: {type(msg).__name__}")
    return _ENCODER.encode(msg)


# A run uses a few hundred keys; parsing one is a regex match, a fair share of a decode.
_parse_key = functools.lru_cache(maxsize=4096)(keys.parse)


def decode(key: str, payload: bytes, limits: Limits = DEFAULT_LIMITS, run: str | None = None) -> Header:
    """Bytes from `key` → message, checking everything but freshness (see `Decoder`)."""
    key = str(key)
    try:
        info = _parse_key(key)
    except ValueError as e:
        raise Rejected(BAD_KEY, str(e), key) from None
    if run is not None and info.run != run:
        raise Rejected(BAD_KEY, f"run {info.run!r}, expected {run!r}", key)
    try:
        msg = _decode(info.kind, bytes(payload), limits)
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
    return _decode(msg.KIND, encode(msg), limits)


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
    """`decode` plus freshness (`transport.freshness`: per key and sender incarnation,
    `seq` strictly increases, by no more than a sane gap) and, given the scenario's robot
    ids, the roster: a key of any other robot id is `UNKNOWN_ROBOT`.

    Tracked per key rather than per sender so that one sender's messages on different keys
    (different priorities, a delayed key) may interleave without false rejections.
    """

    def __init__(self, limits: Limits = DEFAULT_LIMITS, run: str | None = None,
                 counter: RejectCounter | None = None, robots: Collection[int] | None = None):
        self.limits = DEFAULT_LIMITS if limits == DEFAULT_LIMITS else limits
        self.run = run
        self.counter = counter if counter is not None else RejectCounter()
        self.robots = None if robots is None else frozenset(robots)
        self._fresh = freshness.Freshness()

    def decode(self, key: str, payload: bytes) -> Header:
        """Raises Rejected (already counted)."""
        try:
            msg = decode(key, payload, self.limits, self.run)
            key = str(key)
            if self.robots is not None:
                subject = _parse_key(key).subject
                if subject is not None and subject not in self.robots:
                    raise Rejected(UNKNOWN_ROBOT, f"robot {subject} is not in the scenario", key)
            stale = self._fresh.check(key, msg.inc, msg.seq)  # last: it adopts the seq
            if stale is not None:
                raise Rejected(*stale, key)
        except Rejected as r:
            self.counter.add(r)
            raise
        return msg

    def try_decode(self, key: str, payload: bytes) -> Header | None:
        try:
            return self.decode(key, payload)
        except Rejected:
            return None
