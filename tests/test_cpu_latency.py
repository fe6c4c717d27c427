"""The CPU latency request (`rtt.cpu_latency`): a team run keeps the machine's CPUs out of
deep idle while it runs, and only while it runs (docs/runtime.md: a lockstep step over
Zenoh was 14 % shorter with it, median of 8 alternating pairs)."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import threading

import pytest

from rtt import cpu_latency
from rtt.cpu_latency import CpuLatencyError, held

from runtime_util import ENV, holders

DEVICE = cpu_latency.DEVICE
writable = os.path.exists(DEVICE) and os.access(DEVICE, os.W_OK)
needs_device = pytest.mark.skipif(not writable, reason=f"{DEVICE} is not writable here")


def _requested_us() -> int:
    """The latency the kernel now grants every CPU (the least of all held requests)."""
    with open(DEVICE, "rb") as f:
        return struct.unpack("=i", f.read(4))[0]


def test_a_held_request_writes_zero_and_is_released_when_the_block_ends(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    with held("auto", str(dev)) as outcome:
        assert outcome == cpu_latency.HELD
        assert os.getpid() in holders(str(dev))  # open for the whole block
        assert dev.read_bytes() == struct.pack("=i", 0)
    assert os.getpid() not in holders(str(dev))


def test_off_never_opens_the_device(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    with held("off", str(dev)) as outcome:
        assert outcome == cpu_latency.OFF
    assert not dev.exists()


def test_a_device_it_cannot_open_is_a_note_under_auto_and_a_refusal_under_on(tmp_path):
    missing = str(tmp_path / "no" / "device")
    with held("auto", missing) as outcome:
        assert outcome.startswith("unavailable: cannot open") and missing in outcome
    with pytest.raises(CpuLatencyError, match="cannot open"):
        with held("on", missing):
            pass
    with pytest.raises(ValueError, match="one of auto, on, off"):
        with held("always", missing):
            pass


@needs_device
def test_the_real_request_holds_the_kernel_at_zero_and_gives_it_back():
    before = _requested_us()
    with held("on") as outcome:
        assert outcome == cpu_latency.HELD
        assert _requested_us() == 0
    if before != 0:  # another holder on this machine keeps it at 0 anyway
        assert _requested_us() == before


@needs_device
def test_a_run_holds_it_while_it_runs_and_says_so_in_metrics(tmp_path):
    """The launcher of `rtt run` holds the request from before the first step to its end
    (auto), and `--cpu-latency off` never takes it."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "rtt.cli", "run", "sensing", "--clock",
                             "wall", "--steps", "40", "--out", str(out), "--no-report",
                             "--no-rerun"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV)
    hung = threading.Timer(120, proc.kill)
    hung.start()
    try:
        for line in proc.stderr:  # progress lines ("step 8/40"): the team is stepping
            if line.startswith("step ") and int(line.split()[1].split("/")[0]) >= 8:
                break
        assert proc.pid in holders(DEVICE)
        assert _requested_us() == 0
        rest = proc.communicate()
    finally:
        hung.cancel()
    assert proc.returncode == 0, rest
    assert proc.pid not in holders(DEVICE)
    assert json.loads((out / "metrics.json").read_text())["run"]["cpu_latency"] == "held"

    lock = tmp_path / "off"
    done = subprocess.run([sys.executable, "-m", "rtt.cli", "run", "sensing", "--steps", "5",
                           "--out", str(lock), "--no-report", "--no-rerun", "--quiet",
                           "--cpu-latency", "off"],
                          capture_output=True, text=True, env=ENV, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads((lock / "metrics.json").read_text())["run"]["cpu_latency"] == "off"


def test_a_run_that_fell_behind_without_the_request_names_it():
    from rtt.run_cmd import behind_line

    m = {"steps": 10, "per_robot": {"0": {}}, "deadlines_missed": {"0": 2},
         "run": {"cpu_latency": "unavailable: cannot open /dev/cpu_dma_latency: "
                 "Permission denied"}}
    line = behind_line(m, "wall")
    assert "Permission denied" in line and "--cpu-latency" in line
    m["run"]["cpu_latency"] = "held"
    assert "--cpu-latency" not in behind_line(m, "wall")


def test_on_that_cannot_be_held_refuses_before_an_earlier_run_is_cleared(tmp_path, monkeypatch,
                                                                        capfd):
    """`--cpu-latency on --force` on a machine that cannot hold the request: one line, exit 2,
    and the earlier run in --out still there (the refusal used to come after --force had
    cleared it and the planner was built)."""
    from rtt.cli import main

    monkeypatch.setattr(cpu_latency, "_request",
                        lambda device: (None, f"cannot open {device}: Permission denied"))
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text('{"earlier": true}')
    code = main(["run", "sensing", "--out", str(out), "--force", "--cpu-latency", "on",
                 "--quiet", "--no-report"])
    err = capfd.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "Permission denied" in err[0], err
    assert (out / "metrics.json").read_text() == '{"earlier": true}'
