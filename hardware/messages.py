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
msgpack), the same rule that anything malformed is dropped and counted, never raised.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field, fields
from typing import ClassVar

import msgpack

from transport import keys

VERSION = 1
COMMAND_MODES = ("fly", "hold", "takeoff", "land")
# Flight states a gateway reports for a drone.
FLIGHT = ("connecting", "idle", "takeoff", "flying", "hover", "landing", "landed", "estop",
          "lost", "failed")
MAX_POSITION = 1e3  # m; anything farther is not a position in a flight arena
MAX_SPEED = 10.0  # m/s on the wire; the gateway clamps far lower
MAX_DURATION = 5.0  # s, one command's period
TEXT = 256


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


@dataclass(slots=True, kw_only=True)
class HwHeader:
    v: int = VERSION
    src: str = ""
    seq: int = 0
    t: float = 0.0
    KIND: ClassVar[str] = ""


@dataclass(slots=True)
class DroneCommand(HwHeader):
    """`fly`: velocity (2,) m/s for `duration` s, then hold; `hold`: keep-alive, keep the
    position; `takeoff`/`land`: the sequences. Every command proves the robot alive."""

    robot: int
    mode: str
    velocity: list[float] = field(default_factory=lambda: [0.0, 0.0])
    duration: float = 0.0
    KIND: ClassVar[str] = "cmd"


@dataclass(slots=True)
class DroneState(HwHeader):
    robot: int
    flight: str  # one of FLIGHT
    position: list[float]  # [3] m, stateEstimate.x/y/z
    vbat: float  # V, pm.vbat
    cmd_done: int = -1  # seq of the last `fly` command whose period is flown (or refused)
    setpoint: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # [3] last sent
    reason: str = ""  # why it is not flying (refused take-off, battery, watchdog, e-stop …)
    KIND: ClassVar[str] = "state"


@dataclass(slots=True)
class GatewayStatus(HwHeader):
    radio: int
    drones: list[dict] = field(default_factory=list)  # {robot, uri, flight, reason}
    KIND: ClassVar[str] = "gateway"


@dataclass(slots=True)
class TargetFeed(HwHeader):
    """Target positions from motion capture (or any tracker), world frame, N×2 m."""

    positions: list[list[float]]
    KIND: ClassVar[str] = "targets"


@dataclass(slots=True)
class Estop(HwHeader):
    reason: str = ""
    KIND: ClassVar[str] = "estop"


TYPES = {c.KIND: c for c in (DroneCommand, DroneState, GatewayStatus, TargetFeed, Estop)}


class Invalid(ValueError):
    pass


def parse_key(key: str) -> tuple[str, str, int | None]:
    """key → (run, kind, robot or radio id or None)."""
    m = _KEY_RE.match(str(key))
    if not m:
        raise Invalid(f"not a gateway-channel key: {key!r}")
    run, rid, kind, radio, targets, estop = m.groups()
    if kind:
        return run, kind, int(rid)
    if radio is not None:
        return run, "gateway", int(radio)
    return run, "targets" if targets else "estop", None


def encode(msg: HwHeader) -> bytes:
    data = {"type": msg.KIND, **{f.name: getattr(msg, f.name) for f in fields(msg)}}
    return msgpack.packb(data, use_bin_type=True)


def _finite(x, bound: float, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise Invalid(f"{what}: not a number")
    x = float(x)
    if not math.isfinite(x) or abs(x) > bound:
        raise Invalid(f"{what}: {x} not finite or beyond {bound}")
    return x


def _vec(v, n: int, bound: float, what: str) -> list[float]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise Invalid(f"{what}: want {n} numbers")
    return [_finite(x, bound, what) for x in v]


def _int(x, what: str, lo: int = 0, hi: int = (1 << 63) - 1) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or not lo <= x <= hi:
        raise Invalid(f"{what}: not an int in [{lo}, {hi}]")
    return x


def _text(x, what: str) -> str:
    if not isinstance(x, str) or len(x) > TEXT:
        raise Invalid(f"{what}: not a string of ≤ {TEXT} chars")
    return x


def decode(key: str, payload: bytes) -> HwHeader:
    """Validated message, or Invalid. The key's kind and robot must match the payload."""
    _, kind, ident = parse_key(key)
    if len(payload) > 1 << 16:
        raise Invalid("oversize")
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=False, max_array_len=4096,
                               max_map_len=256)
    except Exception as exc:
        raise Invalid(f"undecodable: {exc}") from None
    if not isinstance(data, dict) or data.get("type") != kind:
        raise Invalid("kind mismatch")
    if data.get("v") != VERSION:
        raise Invalid(f"version {data.get('v')!r}")
    cls = TYPES[kind]
    names = {f.name for f in fields(cls)}
    got = set(data) - {"type"}
    if got != names:
        raise Invalid(f"fields {sorted(got ^ names)}")
    d = {k: data[k] for k in names}
    _int(d["v"], "v")
    _int(d["seq"], "seq")
    _finite(d["t"], 1e12, "t")
    _text(d["src"], "src")
    if kind in ("cmd", "state"):
        if _int(d["robot"], "robot", 0, 255) != ident:
            raise Invalid("robot field differs from the key")
        if kind == "cmd" and d["src"] != keys.robot_sender(ident):
            raise Invalid("spoofed sender")
    if kind == "cmd":
        if d["mode"] not in COMMAND_MODES:
            raise Invalid(f"mode {d['mode']!r}")
        d["velocity"] = _vec(d["velocity"], 2, MAX_SPEED, "velocity")
        d["duration"] = _finite(d["duration"], MAX_DURATION, "duration")
        if d["duration"] < 0:
            raise Invalid("negative duration")
    elif kind == "state":
        if d["flight"] not in FLIGHT:
            raise Invalid(f"flight {d['flight']!r}")
        d["position"] = _vec(d["position"], 3, MAX_POSITION, "position")
        d["setpoint"] = _vec(d["setpoint"], 3, MAX_POSITION, "setpoint")
        d["vbat"] = _finite(d["vbat"], 100.0, "vbat")
        _int(d["cmd_done"], "cmd_done", -1)
        _text(d["reason"], "reason")
    elif kind == "gateway":
        if _int(d["radio"], "radio", 0, 255) != ident:
            raise Invalid("radio field differs from the key")
        if not isinstance(d["drones"], list) or len(d["drones"]) > 256:
            raise Invalid("drones")
    elif kind == "targets":
        pos = d["positions"]
        if not isinstance(pos, list) or len(pos) > 1024:
            raise Invalid("positions")
        d["positions"] = [_vec(p, 2, MAX_POSITION, "positions") for p in pos]
    elif kind == "estop":
        _text(d["reason"], "reason")
    return cls(**d)


def as_dict(msg: HwHeader) -> dict:
    return asdict(msg)
