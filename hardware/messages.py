"""The gateway channel: keys and messages between robot processes and radio gateways.

```
rtt/<run>/hw/<robot>/cmd       DroneCommand   robot process → its gateway
rtt/<run>/hw/<robot>/state     DroneState     gateway → robot process (and anyone watching)
rtt/<run>/hw/gateway/<radio>   GatewayStatus  gateway → operators, 2 Hz
rtt/<run>/hw/targets           TargetFeed     motion-capture bridge → robot processes
rtt/<run>/hw/estop             Estop          `rtt estop` → every gateway
rtt/<run>/alive/gateway/<radio>  liveliness token of a gateway
```
Gateways subscribe to `rtt/*/hw/estop`: an e-stop published under any run id stops them,
since an operator reaching for it must not have to get the run id right.

These keys sit beside the team key space of `transport.keys` and are encoded here, not by
`transport.codec` (whose kinds are closed): the same envelope (`type, v, src, seq, t`,
msgpack), the same rule that anything malformed is dropped and counted, never raised. The
schema is declared the same way (msgspec Structs, a tagged union on `type`, constraints on
the types) and `Invalid`'s text starts with the `transport.codec` reason.
"""

# No `from __future__ import annotations`: msgspec reads the annotations as objects.

import re
from typing import Annotated, Any, ClassVar, Literal, Union

import msgspec
from msgspec import Meta

from transport import codec, keys

VERSION = 1
COMMAND_MODES = ("fly", "hold", "takeoff", "land")
# Flight states a gateway reports for a drone.
FLIGHT = ("connecting", "idle", "takeoff", "flying", "hover", "landing", "landed", "estop",
          "lost", "failed")
MAX_POSITION = 1e3  # m; anything farther is not a position in a flight arena
MAX_SPEED = 10.0  # m/s on the wire; the gateway clamps far lower
MAX_DURATION = 5.0  # s, one command's period
TEXT = 256
MAX_PAYLOAD = 1 << 16


def hw_prefix(run: str) -> str:
    return f"{keys.prefix(run)}/hw"


def cmd_key(run: str, robot: int) -> str:
    return f"{hw_prefix(run)}/{_rid(robot)}/cmd"


def state_key(run: str, robot: int) -> str:
    return f"{hw_prefix(run)}/{_rid(robot)}/state"


def gateway_key(run: str, radio: int) -> str:
    return f"{hw_prefix(run)}/gateway/{_rid(radio)}"


def targets_key(run: str) -> str:
    return f"{hw_prefix(run)}/targets"


def estop_key(run: str) -> str:
    return f"{hw_prefix(run)}/estop"


ESTOP_ANY_RUN = f"{keys.ROOT}/*/hw/estop"


def _rid(robot) -> int:
    if isinstance(robot, bool) or not isinstance(robot, int) or not 0 <= robot <= 255:
        raise ValueError(f"robot/radio id must be an int in [0, 255], got {robot!r}")
    return robot


_KEY_RE = re.compile(r"^rtt/([A-Za-z0-9_.-]{1,64})/hw/(?:(\d{1,3})/(cmd|state)|gateway/(\d{1,3})"
                     r"|(targets)|(estop))$")


def _bounded(bound: float):
    return Annotated[float, Meta(ge=-bound, le=bound)]  # both sides: NaN and ±inf never pass


def _vector(bound: float, n: int):
    return Annotated[list[_bounded(bound)], Meta(min_length=n, max_length=n)]


Count = Annotated[int, Meta(ge=0, le=(1 << 63) - 1)]
Id = Annotated[int, Meta(ge=0, le=255)]
Text = Annotated[str, Meta(max_length=TEXT)]
Position = _vector(MAX_POSITION, 3)  # m


class HwHeader(msgspec.Struct, kw_only=True, tag_field="type", forbid_unknown_fields=True):
    v: Literal[VERSION] = VERSION
    src: Text = ""
    seq: Count = 0
    inc: Count = 0  # the sender's incarnation (transport.freshness); 0: an older sender
    t: _bounded(1e12) = 0.0
    KIND: ClassVar[str] = ""  # = the struct's tag (set below)


class DroneCommand(HwHeader, tag="cmd"):
    """`fly`: velocity (2,) m/s for `duration` s, then hold; `hold`: keep-alive, keep the
    position; `takeoff`/`land`: the sequences. Every command proves the robot alive."""

    robot: Id
    mode: Literal[COMMAND_MODES]
    velocity: _vector(MAX_SPEED, 2) = msgspec.field(default_factory=lambda: [0.0, 0.0])
    duration: Annotated[float, Meta(ge=0.0, le=MAX_DURATION)] = 0.0


class DroneState(HwHeader, tag="state"):
    robot: Id
    flight: Literal[FLIGHT]
    position: Position  # [3] m, stateEstimate.x/y/z
    vbat: _bounded(100.0)  # V, pm.vbat
    cmd_done: Annotated[int, Meta(ge=-1, le=(1 << 63) - 1)] = -1  # seq of the last `fly`
    # command whose period is flown (or refused)
    setpoint: Position = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])  # [3] last sent
    reason: Text = ""  # why it is not flying (refused take-off, battery, watchdog, e-stop …)


class GatewayStatus(HwHeader, tag="gateway"):
    radio: Id
    # {robot, uri, flight, reason}
    drones: Annotated[list[dict[str, Any]], Meta(max_length=256)] = []


class TargetFeed(HwHeader, tag="targets"):
    """Target positions from motion capture (or any tracker), world frame, N×2 m."""

    positions: Annotated[list[_vector(MAX_POSITION, 2)], Meta(max_length=1024)]


class Estop(HwHeader, tag="estop"):
    reason: Text = ""


HwMessage = Union[DroneCommand, DroneState, GatewayStatus, TargetFeed, Estop]
TYPES: dict[str, type] = {}
for _cls in HwMessage.__args__:
    _cls.KIND = _cls.__struct_config__.tag
    TYPES[_cls.KIND] = _cls
del _cls

_DECODER = msgspec.msgpack.Decoder(HwMessage)
_ENCODER = msgspec.msgpack.Encoder(enc_hook=codec.enc_hook)
_N_KEYS = {k: len(c.__struct_fields__) + 1 for k, c in TYPES.items()}


class Invalid(ValueError):
    """Why a message was dropped: `str(exc)` starts with a `transport.codec` reason."""


def parse_key(key: str) -> tuple[str, str, int | None]:
    """key → (run, kind, robot or radio id or None)."""
    m = _KEY_RE.match(str(key))
    if not m:
        raise Invalid(f"{codec.BAD_KEY}: not a gateway-channel key: {key!r}")
    run, rid, kind, radio, targets, estop = m.groups()
    if kind:
        return run, kind, int(rid)
    if radio is not None:
        return run, "gateway", int(radio)
    return run, "targets" if targets else "estop", None


def encode(msg: HwHeader) -> bytes:
    return _ENCODER.encode(msg)


def decode(key: str, payload: bytes) -> HwHeader:
    """Validated message, or Invalid. The key's kind and robot must match the payload."""
    _, kind, ident = parse_key(key)
    if len(payload) > MAX_PAYLOAD:
        raise Invalid(f"{codec.OVERSIZE}: {len(payload)} bytes")
    try:
        msg = _DECODER.decode(payload)
    except msgspec.ValidationError as exc:  # (a subclass of DecodeError)
        raise Invalid(f"{codec.rejection_reason(kind, payload, str(exc), VERSION)}: {exc}") from None
    except msgspec.DecodeError as exc:
        raise Invalid(f"{codec.UNDECODABLE}: {exc}") from None
    if msg.KIND != kind:
        raise Invalid(f"{codec.KIND_MISMATCH}: {msg.KIND!r} on a {kind!r} key")
    if codec.map_len(payload) != _N_KEYS[kind]:  # every field is sent, defaults included
        data = msgspec.msgpack.decode(payload)
        # (`inc` came after the first release: an older sender may leave it out)
        missing = [f for f in type(msg).__struct_fields__ if f not in data and f != "inc"]
        if missing:
            reason = codec.envelope_reason(data, kind, VERSION) or codec.MISSING_FIELD
            raise Invalid(f"{reason}: {missing}")
    if kind in ("cmd", "state") and msg.robot != ident:
        raise Invalid(f"{codec.SPOOFED}: robot field differs from the key")
    if kind == "cmd" and msg.src != keys.robot_sender(ident):
        raise Invalid(f"{codec.SPOOFED}: src {msg.src[:40]!r}")
    if kind == "gateway" and msg.radio != ident:
        raise Invalid(f"{codec.SPOOFED}: radio field differs from the key")
    return msg
