"""The key space: every key lives under `rtt/<run>/` so concurrent runs and tests never meet.

```
rtt/<run>/world/truth              TargetTruth    sender "world"
rtt/<run>/world/status/<robot>     RobotStatus    sender "world"
rtt/<run>/world/tick               Tick           sender "world"
rtt/<run>/world/control            Control        sender "world"
rtt/<run>/robot/<id>/meas          Measurement    sender "robot/<id>"
rtt/<run>/robot/<id>/health        Health         sender "robot/<id>"
rtt/<run>/robot/<id>/rejoin        Rejoin         sender "robot/<id>"
rtt/<run>/group/<id>/plan          Plan           sender "robot/<id>" (the coordinator)
rtt/<run>/group/<id>/estimate      GroupEstimate  sender "robot/<id>"
rtt/<run>/report/<id>              Report         sender "robot/<id>" (to the referee)
rtt/<run>/alive/<role>/<id>        liveliness token (no payload)
```
Team traffic (the robots' radio) is `robot/**` and `group/**`; `world/**` is the simulator's
physics and never passes through a link gate.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "rtt"
WORLD = "world"

# Kinds carried by each key family; codec maps them to message classes.
WORLD_KINDS = ("truth", "tick", "control", "fault")
ROBOT_KINDS = ("meas", "health", "rejoin")
GROUP_KINDS = ("plan", "estimate")
ALL_KINDS = ("truth", "status", "tick", "control", "fault") + ROBOT_KINDS + GROUP_KINDS + ("report",)

# Zenoh reserves `* $ ? # /` in chunks; a run id is one plain chunk.
_RUN_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_ROLE_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def check_run(run: str) -> str:
    if not isinstance(run, str) or not _RUN_RE.match(run):
        raise ValueError(f"run id must match {_RUN_RE.pattern}, got {run!r}")
    return run


def _robot_id(robot) -> int:
    if isinstance(robot, bool) or not isinstance(robot, int) or robot < 0:
        raise ValueError(f"robot id must be a non-negative int, got {robot!r}")
    return robot


def prefix(run: str) -> str:
    return f"{ROOT}/{check_run(run)}"


def world_truth(run: str) -> str:
    return f"{prefix(run)}/world/truth"


def world_status(run: str, robot: int) -> str:
    return f"{prefix(run)}/world/status/{_robot_id(robot)}"


def world_tick(run: str) -> str:
    return f"{prefix(run)}/world/tick"


def world_control(run: str) -> str:
    return f"{prefix(run)}/world/control"


def world_fault(run: str) -> str:
    return f"{prefix(run)}/world/fault"


def robot_key(run: str, robot: int, kind: str) -> str:
    if kind not in ROBOT_KINDS:
        raise ValueError(f"robot key kind must be one of {ROBOT_KINDS}, got {kind!r}")
    return f"{prefix(run)}/robot/{_robot_id(robot)}/{kind}"


def robot_meas(run: str, robot: int) -> str:
    return robot_key(run, robot, "meas")


def robot_health(run: str, robot: int) -> str:
    return robot_key(run, robot, "health")


def robot_rejoin(run: str, robot: int) -> str:
    return robot_key(run, robot, "rejoin")


def group_key(run: str, coordinator: int, kind: str) -> str:
    if kind not in GROUP_KINDS:
        raise ValueError(f"group key kind must be one of {GROUP_KINDS}, got {kind!r}")
    return f"{prefix(run)}/group/{_robot_id(coordinator)}/{kind}"


def group_plan(run: str, coordinator: int) -> str:
    return group_key(run, coordinator, "plan")


def group_estimate(run: str, coordinator: int) -> str:
    return group_key(run, coordinator, "estimate")


def report(run: str, robot: int) -> str:
    """A robot's per-step report to the referee: metrics, not team radio, so never gated."""
    return f"{prefix(run)}/report/{_robot_id(robot)}"


def report_expr(run: str) -> str:
    return f"{prefix(run)}/report/*"


def alive(run: str, role: str, ident) -> str:
    role = str(role)
    ident = str(ident)
    if not _ROLE_RE.match(role) or not _ROLE_RE.match(ident):
        raise ValueError(f"liveliness role/id must match {_ROLE_RE.pattern}: {role!r}/{ident!r}")
    return f"{prefix(run)}/alive/{role}/{ident}"


# Subscription expressions.
def all_expr(run: str) -> str:
    return f"{prefix(run)}/**"


def world_expr(run: str) -> str:
    return f"{prefix(run)}/world/**"


def team_exprs(run: str) -> tuple[str, str]:
    return f"{prefix(run)}/robot/**", f"{prefix(run)}/group/**"


def alive_expr(run: str) -> str:
    return f"{prefix(run)}/alive/**"


def robot_sender(robot: int) -> str:
    return f"robot/{_robot_id(robot)}"


@dataclass(frozen=True, slots=True)
class KeyInfo:
    run: str
    kind: str  # one of ALL_KINDS
    sender: str  # "world" or "robot/<id>": what the payload's `src` must say
    subject: int | None  # the robot the key is about (status, robot/*, group/*), else None

    @property
    def team(self) -> bool:
        return self.sender != WORLD and self.kind != "report"


def _parse_id(chunk: str) -> int:
    # Reject "+1", " 1", "01" so one robot has exactly one key.
    if not chunk.isdigit() or (len(chunk) > 1 and chunk[0] == "0") or not chunk.isascii():
        raise ValueError(f"bad robot id chunk {chunk!r}")
    return int(chunk)


def parse(key: str) -> KeyInfo:
    """Key → KeyInfo; ValueError for anything outside the key space (liveliness keys included)."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != ROOT or not _RUN_RE.match(parts[1]):
        raise ValueError(f"not an rtt key: {key!r}")
    run, family, rest = parts[1], parts[2], parts[3:]
    if family == "world":
        if len(rest) == 1 and rest[0] in WORLD_KINDS:
            return KeyInfo(run, rest[0], WORLD, None)
        if len(rest) == 2 and rest[0] == "status":
            return KeyInfo(run, "status", WORLD, _parse_id(rest[1]))
    elif family in ("robot", "group") and len(rest) == 2:
        kinds = ROBOT_KINDS if family == "robot" else GROUP_KINDS
        if rest[1] in kinds:
            rid = _parse_id(rest[0])
            return KeyInfo(run, rest[1], f"robot/{rid}", rid)
    elif family == "report" and len(rest) == 1:
        rid = _parse_id(rest[0])
        return KeyInfo(run, "report", f"robot/{rid}", rid)
    raise ValueError(f"not an rtt message key: {key!r}")


def sender_id(key: str) -> int | None:
    """The robot id in a robot/<id>/… or group/<id>/… key, else None."""
    parts = str(key).split("/")
    if len(parts) >= 4 and parts[2] in ("robot", "group") and parts[3].isdigit():
        return int(parts[3])
    return None


def is_team(key: str) -> bool:
    """True for robot/** and group/** keys; world keys and foreign keys are not team radio."""
    parts = str(key).split("/")
    return len(parts) >= 3 and parts[0] == ROOT and parts[2] in ("robot", "group")


def parse_alive(key: str) -> tuple[str, str, str]:
    """`rtt/<run>/alive/<role>/<id>` → (run, role, id)."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != "alive":
        raise ValueError(f"not a liveliness key: {key!r}")
    return parts[1], parts[3], parts[4]
