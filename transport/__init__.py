"""Zenoh transport for rtt: session settings, the key space, typed messages and their
validating msgpack codec, the link gate (jamming and injected faults), liveliness
membership, and `Bus`, which puts them together for one process. See docs/protocol.md."""

from . import keys
from .bus import Bus
from .session import init_zenoh_logging
from .codec import DEFAULT_LIMITS, REASONS, Decoder, Limits, RejectCounter, Rejected, decode, encode, validate
from .config import (
    DEFAULT_LEASE_MS,
    SessionSettings,
    free_tcp_port,
    free_tcp_ports,
    load_settings,
    loopback_settings,
    mesh_member,
    mesh_settings,
)
from .gate import Fault, LinkGate, parse_duration, parse_fault
from .membership import MemberEvent, MembershipWatcher, declare_alive
from .messages import (
    MESSAGE_TYPES,
    MODES,
    SCHEMA_VERSION,
    Control,
    GroupEstimate,
    Header,
    Health,
    Measurement,
    Message,
    Plan,
    Rejoin,
    RobotStatus,
    TargetTruth,
    Tick,
    ZoneInfo,
)

__all__ = [
    "keys", "Bus", "init_zenoh_logging",
    "DEFAULT_LIMITS", "REASONS", "Decoder", "Limits", "RejectCounter", "Rejected",
    "decode", "encode", "validate",
    "DEFAULT_LEASE_MS", "SessionSettings", "free_tcp_port", "free_tcp_ports", "load_settings",
    "loopback_settings", "mesh_member", "mesh_settings",
    "Fault", "LinkGate", "parse_duration", "parse_fault",
    "MemberEvent", "MembershipWatcher", "declare_alive",
    "MESSAGE_TYPES", "MODES", "SCHEMA_VERSION", "Control", "GroupEstimate", "Header", "Health",
    "Measurement", "Message", "Plan", "Rejoin", "RobotStatus", "TargetTruth", "Tick",
    "ZoneInfo",
]
