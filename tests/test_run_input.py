"""`rtt run` and `rtt plan-bench` refuse what cannot work with one line and exit 2, before
anything starts, and a run directory holds one run. Each case is what a user hit: a fault
that silently never fired, a traceback from every robot process, a first run's picture
left beside a second run's numbers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

import pytest

from rtt.run_cmd import prepare_out, stopped_early
from transport.gate import cannot_fire, parse_fault

from runtime_util import ENV, ctrl_c_as_in_a_terminal, rtt


def _one_line_exit_2(proc, *words):
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


# ---- faults that cannot fire -----------------------------------------------------------------

@pytest.mark.parametrize("spec, why", [
    ("kill:robot9@5", "no robot 9"),
    ("kill:leader@999", "after the run's end"),
    ("partition:0,1|2,3@1", "no robot 2, 3"),
    ("drop:robot5=0.5@1+1", "no robot 5"),
])
def test_a_fault_that_could_never_fire_is_named(spec, why):
    problem = cannot_fire(parse_fault(spec), robots=[0, 1], run_s=30.0)
    assert problem is not None and why in problem and spec in problem


def test_a_fault_that_can_fire_passes():
    for spec in ("kill:leader@1.8", "freeze:robot1@5+0.3", "partition:0|1@2+1"):
        assert cannot_fire(parse_fault(spec), robots=[0, 1], run_s=30.0) is None


@pytest.mark.parametrize("args, words", [
    (["--fault", "kill:robot9@5"], ["--fault", "no robot 9"]),
    (["--fault", "kill:leader@999", "--steps", "20"], ["after the run's end"]),
    (["--fault", "partition:0,1|2,3@1"], ["no robot 2, 3"]),
    (["--seed", "-1"], ["--seed"]),
    (["--horizon", "0"], ["--horizon", "1 .. 20"]),
    (["--horizon", "21"], ["--horizon", "1 .. 20"]),
])
def test_rtt_run_refuses_before_starting(tmp_path, args, words):
    out = tmp_path / "run"
    proc = rtt("run", "sensing", "--out", str(out), "--quiet", *args, timeout=60)
    _one_line_exit_2(proc, *words)
    assert not (out / "metrics.json").exists()


# ---- the run directory --------------------------------------------------------------------------

def test_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    proc = rtt("run", "sensing", "--out", str(f), "--quiet", "--transport", "memory",
               timeout=60)
    _one_line_exit_2(proc, "--out", "is a file")
    assert f.read_text() == "x"  # loses nothing


def test_out_that_cannot_be_written_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        problem = prepare_out(ro / "run", force=False)
        import os
        if os.geteuid() == 0:  # root writes anywhere: the probe is the check that remains
            assert problem is None
        else:
            assert problem and "cannot write" in problem
    finally:
        ro.chmod(0o700)


def test_a_second_run_into_one_directory_is_refused_and_force_replaces_it(tmp_path):
    out = tmp_path / "run"
    first = rtt("run", "sensing", "--out", str(out), "--quiet", "--transport", "memory",
                "--steps", "5", timeout=120)
    assert first.returncode == 0, first.stderr
    (out / "report.png").write_bytes(b"the first run's picture")
    again = rtt("run", "sensing", "--out", str(out), "--quiet", "--transport", "memory",
                "--steps", "5", "--no-report", timeout=120)
    _one_line_exit_2(again, "holds an earlier run", "--force")
    assert (out / "report.png").read_bytes() == b"the first run's picture"  # untouched
    forced = rtt("run", "sensing", "--out", str(out), "--quiet", "--transport", "memory",
                 "--steps", "5", "--no-report", "--force", timeout=120)
    assert forced.returncode == 0, forced.stderr
    assert not (out / "report.png").exists()  # the first run's files went with it
    assert json.loads((out / "metrics.json").read_text())["steps"] == 5


# ---- a truncated run --------------------------------------------------------------------------

def test_a_run_whose_reports_stop_part_way_is_not_a_success():
    full = {"steps": 10, "trace": [1.0] * 10}
    assert not stopped_early(full)
    assert not stopped_early({"steps": 10, "trace": [1.0, None] + [1.0] * 8})  # one late step
    assert stopped_early({"steps": 10, "trace": [1.0] * 4 + [None] * 6})  # a stop at step 4
    assert stopped_early({"steps": 10, "trace": [1.0] * 4})  # the world ended early


# ---- plan-bench ---------------------------------------------------------------------------------

@pytest.mark.parametrize("flag, value", [("--robots", "0"), ("--robots", "-1"),
                                         ("--targets", "0"), ("--solves", "0"),
                                         ("--horizon", "0"), ("--horizon", "21")])
def test_plan_bench_refuses_empty_sizes_and_a_horizon_past_the_limit(flag, value):
    """--horizon 21 was accepted (plan-bench checked only its lower bound) and compiled a
    problem `rtt run` refuses."""
    proc = rtt("plan-bench", flag, value, timeout=60)
    _one_line_exit_2(proc, flag)


# ---- the one line a wall-clock run that fell behind prints -----------------------------------

def test_a_run_that_fell_behind_says_so_with_the_worst_robots_and_the_clock_slip():
    from rtt.run_cmd import behind_line

    m = {"steps": 10, "per_robot": {"0": {}, "1": {}},
         "deadlines_missed": {"0": 3, "1": 0}, "clock_slip_s": {"end": 0.2, "max": 1.25}}
    line = behind_line(m, "wall")
    assert "3 of 20 robot-steps" in line and "robot 0: 3" in line and "robot 1" not in line
    assert "slipped up to 1.2 s" in line
    assert behind_line(m, "sim") is None  # lockstep has no deadlines
    assert behind_line(dict(m, deadlines_missed={"0": 0, "1": 0}), "wall") is None


def test_progress_into_a_log_is_lines_not_carriage_returns(tmp_path):
    """stderr to a file or a pipe (CI): every update ran into one line, "step 10/50step 20/50"."""
    proc = rtt("run", "sensing", "--transport", "memory", "--steps", "20", "--out",
               str(tmp_path / "run"), "--no-report")
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stderr
    lines = [x for x in proc.stderr.splitlines() if x.startswith("step ")]
    assert lines[-1] == "step 20/20" and len(lines) == 10, lines


def test_rtt_says_its_version():
    proc = rtt("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("rtt "), proc.stdout + proc.stderr
    assert proc.stdout.split()[1] not in ("", "unknown")  # the installed distribution's


def test_ctrl_c_says_where_the_partial_results_are_and_writes_them(tmp_path):
    """Ctrl-C left the progress line dangling and said nothing of what was written. And a
    terminal's Ctrl-C, which reaches the whole process group, left no metrics.json: the
    world, interrupted and then stopped by the launcher, died while writing it."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "rtt.cli", "run", "sensing", "--clock",
                             "wall", "--steps", "300", "--out", str(out), "--no-report",
                             "--no-rerun"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV, start_new_session=True,
                            preexec_fn=ctrl_c_as_in_a_terminal)
    hung = threading.Timer(120, proc.kill)  # a run that hangs ends the wait below
    hung.start()
    try:
        for line in proc.stderr:  # the progress lines: a tenth of the run is behind it
            if line.startswith("step 30/300"):
                break
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole group
        rest = proc.stderr.read()
        assert proc.wait() == 130, rest
    finally:
        hung.cancel()
        proc.kill()
        proc.wait()
    said = [x for x in rest.splitlines() if x.startswith("rtt run: interrupted")]
    assert said and f"partial results in {out}" in said[0], rest
    done = json.loads((out / "metrics.json").read_text())["steps_completed"]  # the world's
    assert 20 <= done < 300 and f"({done} of 300 steps)" in said[0], said  # 3 in flight
