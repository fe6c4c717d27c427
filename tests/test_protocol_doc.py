"""docs/protocol.md against the schema the code declares (transport/messages.py): every
message's fields, the header, the kinds, the event kinds and the rejection reasons. A field
added to a Struct and not to the doc, or a doc entry the code lacks, fails here (issue #13:
`report` missing from the doc's kinds, event kinds undocumented)."""

from __future__ import annotations

import re

import msgpack
import pytest

from transport import codec
from transport.messages import (EVENT_KINDS, MESSAGE_TYPES, MODES, EventInfo, Header, Health,
                                Limits, Measurement, Report)

from doc_schema import DocError, DocSchema

# One reading of the doc (tests/doc_schema.py) for every check here and the doc decoder.
SCHEMA = DocSchema()
DOC = SCHEMA.text
ROWS = SCHEMA.rows  # message name → {field: its type in the row, or None}


def _wire_fields(cls) -> list[str]:
    header = set(Header.__struct_encode_fields__)
    return [f for f in cls.__struct_encode_fields__ if f not in header]


def _undocumented(cls, row: dict) -> list[str]:
    return [f for f in _wire_fields(cls) if f not in row]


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
    claimed = {name for name, typ in row.items() if typ is not None}
    assert claimed <= allowed, f"{cls.__name__}: the doc claims {sorted(claimed - allowed)}"


def test_the_header_table_is_the_header():
    assert list(SCHEMA.header) == list(Header.__struct_encode_fields__)


def test_the_kinds_list_is_every_kind():
    assert SCHEMA.kinds == set(MESSAGE_TYPES)


def test_every_event_kind_and_eventinfo_field_is_documented():
    event = SCHEMA.nested["EventInfo"]
    assert list(event) == list(EventInfo.__struct_encode_fields__)
    kinds = [k.strip().strip('"') for k in event["kind"].split("|")]
    assert kinds == list(EVENT_KINDS)


def test_the_mode_line_is_every_mode():
    modes = [m.strip().strip('"') for m in SCHEMA.types["mode"].split("|")]
    assert modes == list(MODES)


def test_every_rejection_reason_is_in_the_reasons_table():
    assert set(codec.REASONS) <= SCHEMA.reasons, sorted(set(codec.REASONS) - SCHEMA.reasons)


def test_the_doc_check_sees_a_field_the_doc_lacks():
    """Health's row with a field the doc never mentions: the check names that one only."""
    class Probe(Header, tag="probe_only"):
        robot: int
        view: list
        flux: float = 0.0

    assert _undocumented(Probe, ROWS["Health"]) == ["flux"]


def _health() -> dict:
    return codec.to_dict(Health(0, 3, "nominal", 0, [0, 1], 256, True, src="robot/0", seq=5,
                                inc=7, t=0.3))


def _report() -> dict:
    return codec.to_dict(Report(0, 5, "local", -1, 1, [0], [[0.0, 0.0]], [[1.0, 0.0, 1.0]],
                                0.5, 2, events=[EventInfo("merge", 0, 5, "", 1)],
                                rejected_by={"replay": 2}, src="robot/0", seq=1))


@pytest.mark.parametrize("key, payload, why", [
    ("robot/0/health", dict(_health(), flux=1.0), "not in its row"),
    ("robot/0/health", dict(_health(), mode="flying"), "not one of"),
    ("robot/0/health", dict(_health(), view=[0, "1"]), "not an int"),
    ("robot/0/health", dict(_health(), step=-1), "outside"),
    ("robot/0/health", dict(_health(), t=2e12), "outside"),
    ("robot/0/health", dict(_health(), type="pose"), "kinds"),
    ("robot/0/pose", _health(), "key table"),
    ("report/0", dict(_report(), events=[dict(_report()["events"][0], kind="teleport")]),
     "not one of"),
    ("report/0", dict(_report(), rejected_by={"grumpy": 1}), "documented reason"),
    ("report/0", dict(_report(), covs=[[1.0, 0.0]]), "3 numbers"),
])
def test_the_doc_decoder_refuses_what_the_doc_does_not_say(key, payload, why):
    """The doc decoder must be able to fail, or a clean recorded run proves nothing."""
    doc = SCHEMA
    assert doc.decode("robot/0/health", _health()) == "Health"
    assert doc.decode("report/0", _report()) == "Report"
    with pytest.raises(DocError, match=why):
        doc.decode(key, payload)


def test_a_recorded_run_decodes_by_the_doc_alone(tmp_path):
    """Every message of a real run (jamming, a rejoin, a killed robot, the last stop), heard
    on the bus and read with a decoder built from docs/protocol.md and nothing else: a field,
    a type value, a range or a key the code sends and the doc lacks fails here."""
    import collections
    import queue

    from runtime_util import Hostile

    doc = SCHEMA
    with Hostile(tmp_path / "run", "comm", "--steps", "120", "--fault", "kill:robot1@6") as h:
        done = h.finish()
        heard = []
        while True:
            try:
                heard.append(h.q.get_nowait())
            except queue.Empty:
                break
        prefix = f"rtt/{h.run}/"
    assert done.returncode == 0, done.stderr
    seen = collections.Counter()
    for key, payload in heard:
        seen[doc.decode(key.removeprefix(prefix), msgpack.unpackb(payload, strict_map_key=False))] += 1
    # Health is sent at start-up only, maybe before this listener was subscribed.
    assert set(doc.rows) - {"Health"} <= set(seen), (sorted(doc.rows), seen)


def _reason_row(reason: str) -> str:
    return re.search(rf"^\| `{reason}` \| (.*) \|$", DOC, re.M).group(1).replace("\\|", "|")


def test_the_limits_in_the_reasons_table_are_the_codecs():
    """The doc allowed a 1e5 m range, solve_ms 1e8, 300 tags and steps ≥ 2⁶³, which the
    codec rejects. Each limit the codec enforces is written in its row, at its value."""
    L = Limits()
    out, big = _reason_row("out_of_range"), _reason_row("oversize")
    for value, documented, text, row in [
        (L.position, 1e4, "|position| or |zone mean| > 1e4 m", out),
        (L.speed, 1e3, "|command| > 1e3 m/s", out),
        (4 * L.position, 4e4, "range ∉ [0, 4e4] m", out),
        (L.bearing_tol, 1e-6, "|bearing| > π + 1e-6", out),
        (L.position, 1e4, "`param` ∉ [0, 1e4]", out),
        (L.members - 1, 255, "robot id ∉ [0, 255]", out),
        (L.targets - 1, 1023, "target index ∉ [0, 1023]", out),
        (L.zones - 1, 255, "zone index ∉ [0, 255]", out),
        (L.max_int, 2**63 - 1, "> 2⁶³ − 1", out),
        (L.max_time, 1e12, "`t` ∉ [0, 1e12] s", out),
        (L.solve_ms, 1e7, "`solve_ms` ∉ [0, 1e7]", out),
        (L.payload_bytes, 1 << 20, "payload > 1 MiB", big),
        (L.targets, 1024, "> 1024 targets or readings", big),
        (L.readings, 1024, "> 1024 targets or readings", big),
        (L.members, 256, "> 256 members, view entries, groups, commands, handed entries, zones",
         big),
        (L.zones, 256, "zones, known zones or events", big),
        (L.members + 1, 257, "> 257 tags in `includes`", big),
        (L.text, 256, "> 256 chars", big),
    ]:
        assert value == documented and text in row, (text, value)


@pytest.mark.parametrize("field, value", [
    ("readings", [[0, 4.1e4, 0.0]]), ("step", 2**63), ("term", 2**63),
])
def test_a_value_past_a_documented_limit_is_rejected(field, value):
    """…and the codec does reject just past each (the other side of the row above)."""
    m = codec.to_dict(Measurement(0, 1, [0.0, 0.0], True, [(0, 1.0, 0.0)], src="robot/0", seq=1))
    m[field] = value
    with pytest.raises(codec.Rejected) as info:
        codec.Decoder(run="r").decode("rtt/r/robot/0/meas", msgpack.packb(m))
    assert info.value.reason == "out_of_range"
