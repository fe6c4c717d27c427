"""docs/protocol.md against the schema the code declares (transport/messages.py): every
message's fields, the header, the kinds, the event kinds and the rejection reasons. A field
added to a Struct and not to the doc, or a doc entry the code lacks, fails here (issue #13:
`report` missing from the doc's kinds, event kinds undocumented)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from transport import codec
from transport.messages import EVENT_KINDS, MESSAGE_TYPES, EventInfo, Header

DOC = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
# A documented field: a backticked lower-case name, alone or followed by its type.
FIELD = re.compile(r"`([a-z_][a-z0-9_]*)(?::[^`]*)?`")


def _rows() -> dict[str, str]:
    """Message name → its row in the Messages table."""
    out = {}
    for line in DOC.splitlines():
        m = re.match(r"\| `([A-Z][A-Za-z]+)` \| (.*) \|$", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def _wire_fields(cls) -> list[str]:
    header = set(Header.__struct_encode_fields__)
    return [f for f in cls.__struct_encode_fields__ if f not in header]


def _undocumented(cls, row: str) -> list[str]:
    documented = set(FIELD.findall(row))
    return [f for f in _wire_fields(cls) if f not in documented]


ROWS = _rows()


@pytest.mark.parametrize("kind", sorted(MESSAGE_TYPES))
def test_every_field_of_every_message_is_documented(kind):
    cls = MESSAGE_TYPES[kind]
    row = ROWS.get(cls.__name__)
    assert row is not None, f"{cls.__name__} has no row in docs/protocol.md"
    missing = _undocumented(cls, row)
    assert not missing, f"{cls.__name__}: {missing} not in its doc row"


@pytest.mark.parametrize("kind", sorted(MESSAGE_TYPES))
def test_no_typed_field_in_the_doc_that_the_message_lacks(kind):
    """A `name: type` entry in a row is a field claim (plain backticked words are values)."""
    cls = MESSAGE_TYPES[kind]
    row = ROWS[cls.__name__]
    # EventInfo is described inside the Report row
    allowed = set(_wire_fields(cls)) | ({f for f in EventInfo.__struct_encode_fields__}
                                        if cls.__name__ == "Report" else set())
    claimed = set(re.findall(r"`([a-z_][a-z0-9_]*): ", row))
    assert claimed <= allowed, f"{cls.__name__}: the doc claims {sorted(claimed - allowed)}"


def test_the_header_table_is_the_header():
    table = DOC.split("### Header (every message)")[1].split("###")[0]
    documented = re.findall(r"^\| `([a-z]+)` \|", table, re.M)
    assert documented == list(Header.__struct_encode_fields__)


def test_the_kinds_list_is_every_kind():
    m = re.search(r"of the key \(`([a-z ]+)`\)", DOC)
    assert m and sorted(m.group(1).split()) == sorted(MESSAGE_TYPES)


def test_every_event_kind_and_eventinfo_field_is_documented():
    row = ROWS["Report"]
    assert all(f"`{k}`" in row for k in EVENT_KINDS), [k for k in EVENT_KINDS if f"`{k}`" not in row]
    fields = re.search(r"`EventInfo` = `\{([^}]*)\}`", row).group(1)
    assert [f.split(":")[0].strip() for f in fields.split(",")] == list(
        EventInfo.__struct_encode_fields__)


def test_every_rejection_reason_is_in_the_reasons_table():
    documented = set(re.findall(r"^\| `([a-z_]+)`(?: / `([a-z_]+)`)? \|", DOC, re.M))
    names = {n for pair in documented for n in pair if n}
    assert set(codec.REASONS) <= names, sorted(set(codec.REASONS) - names)


def test_the_doc_check_sees_a_field_the_doc_lacks():
    """Pose's row with a field the doc never mentions: the check names that one only."""
    class Probe(Header, tag="probe_only"):
        robot: int
        position: list
        flux: float = 0.0

    assert _undocumented(Probe, ROWS["Pose"]) == ["flux"]
