"""Rerun on a real run: every process logs into one recording, read back from run.rrd."""

from __future__ import annotations

import viz
from transport.config import free_tcp_port

from runtime_util import rtt_run


def test_one_recording_from_every_process(tmp_path):
    out = tmp_path / "run"
    m = rtt_run("sensing", out, "--steps", "100")
    s = viz.read_summary(out / "run.rrd")
    assert len(s["recordings"]) == 1
    ents = set(s["entities"])
    assert {"world/robots/robot0", "world/robots/robot1"} <= ents
    assert {"world/targets/target0", "world/targets/target1"} <= ents
    revealed = {e["zone"] for e in m["events"] if e["kind"] == "zone_known"}
    assert revealed, "the run must reveal a zone for this test to mean anything"
    for zone in revealed:
        assert any(p.startswith("world/zones_known/") and f"/{zone}" in p for p in ents), zone
    trace = [v for _, v in sorted(s["scalars"]["plots/trace"])]
    assert trace == m["trace"]
    assert len({row["process"] for row in s["text"]}) >= 2


def test_unreachable_viewer_changes_nothing(tmp_path):
    dead = f"rerun+http://127.0.0.1:{free_tcp_port()}/proxy"  # nothing listens there
    plain = rtt_run("sensing", tmp_path / "plain", "--steps", "60")
    live = rtt_run("sensing", tmp_path / "live", "--steps", "60", "--viewer",
                   "--rerun-connect", dead)
    assert live["trace"] == plain["trace"] and live["events"] == plain["events"]
    assert live["steps_completed"] == 60
    assert (tmp_path / "live" / "run.rrd").stat().st_size > 0
    # Whether a step is late is a matter of time, measured in benchmarks/rerun_overhead.py
    # and in the closing note, not asserted here: on a loaded 2-core machine a wall-clock
    # run misses plan deadlines with or without a viewer.
