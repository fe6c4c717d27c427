"""The bench: the paper's orderings on a small Monte Carlo, Ctrl-C and resume, summary."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rtt.bench import (DOC_BEGIN, DOC_END, REPRODUCIBLE_FLOATS, BenchSpec, RunKey, RunStats,
                       is_complete, load_cells, names_of, run_bench, run_dir, update_doc,
                       worker_pool, write_summary)
from runtime_util import ctrl_c_as_in_a_terminal

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "results.md"


def _env() -> dict[str, str]:
    return dict(os.environ, OPENBLAS_NUM_THREADS="1")


def _doc_command() -> list[str]:
    """The bench command that writes docs/results.md's table (the one with --doc), as its
    words after `rtt`."""
    line = re.search(r"^\.venv/bin/rtt (bench [^\n]+ --doc [^\n]+)$", DOC.read_text(),
                     re.M).group(1)
    return line.split()


def _flag(words: list[str], name: str) -> str:
    return words[words.index(name) + 1]


def _block(text: str) -> str:
    return text[text.index(DOC_BEGIN):text.index(DOC_END)]


@pytest.fixture(scope="module")
def doc_bench(tmp_path_factory):
    """docs/results.md's own command, run as written but into a scratch --out and a copy
    of the doc: the orderings below are judged on the doc's seeds, like with like."""
    tmp = tmp_path_factory.mktemp("docbench")
    words = _doc_command()
    words[words.index("--out") + 1] = str(tmp / "bench")
    words[words.index("--doc") + 1] = str(tmp / "results.md")
    (tmp / "results.md").write_text(DOC.read_text())
    done = subprocess.run([sys.executable, "-m", "rtt.cli", *words], env=_env(), cwd=ROOT,
                          capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr
    return tmp, words


@pytest.fixture(scope="module")
def cells(doc_bench):
    tmp, words = doc_bench
    scenarios = tuple(w for w in words[1:words.index("--seeds")])
    spec = BenchSpec(scenarios, tuple(_flag(words, "--methods").split(",")),
                     int(_flag(words, "--seeds")), tmp / "bench")
    return load_cells(spec, names_of(spec.scenarios))


SEEDS = int(_flag(_doc_command(), "--seeds"))


def test_docs_results_table_regenerates_at_head(doc_bench):
    """docs/results.md's command at HEAD gave other numbers than its table (comm2 vanilla
    MSE 0.338 against 0.233): the planner had changed after the table was written. Any
    change that moves a number must rewrite the table (run the doc's command)."""
    tmp, _ = doc_bench
    assert _block((tmp / "results.md").read_text()) == _block(DOC.read_text())


def _mean_trace(cells, scenario: str, method: str) -> np.ndarray:
    return np.array([s.mean_trace for s in cells[scenario][method].stats])


def _diff_and_noise(cells, scenario: str, a: str, b: str) -> tuple[float, float]:
    """mean(a) − mean(b) and two standard errors of that difference."""
    x, y = _mean_trace(cells, scenario, a), _mean_trace(cells, scenario, b)
    se = np.sqrt(x.var(ddof=1) / len(x) + y.var(ddof=1) / len(y))
    return float(x.mean() - y.mean()), float(2 * se)


@pytest.mark.parametrize("scenario", ["sensing", "mixed"])
def test_vanilla_tracks_worse_than_resilient(cells, scenario):
    diff, noise = _diff_and_noise(cells, scenario, "vanilla", "resilient")
    assert diff > noise, (diff, noise)


def test_oracle_no_worse_than_resilient_on_sensing(cells):
    diff, noise = _diff_and_noise(cells, "sensing", "oracle", "resilient")
    assert diff <= noise, (diff, noise)


@pytest.mark.xfail(strict=True, reason=(
    "mixed: the one-step planner's wedge between C0 and S2 (issue #14) makes oracle worse "
    "than resilient by more than two standard errors at the doc's 10 seeds."))
def test_oracle_no_worse_than_resilient_on_mixed(cells):
    diff, noise = _diff_and_noise(cells, "mixed", "oracle", "resilient")
    assert diff <= noise, (diff, noise)


@pytest.mark.xfail(strict=True, reason=(
    "mixed: individual is not worse than resilient (10 seeds: 0.100 ± 0.014 vs "
    "0.104 ± 0.010, t = −0.7): knowing more zones early also wedges robot 1 between C0 "
    "and S2 (issue #14), which costs what the shared knowledge gains."))
def test_individual_tracks_worse_than_resilient_on_mixed(cells):
    diff, noise = _diff_and_noise(cells, "mixed", "individual", "resilient")
    assert diff > noise, (diff, noise)


def test_resilient_keeps_tracking_after_reveal_sensing_seed5():
    """Regression: the warm-started SQP once accepted the last step's full-speed escape
    command as optimal after one iteration (stale multipliers), step after step, and both
    robots drove into the corners of the box (mean trace 0.202 vs 0.058)."""
    from rtt.memory_run import run_memory
    from tracking.scenario import load_scenario

    sc = load_scenario("sensing")
    resilient = np.mean(run_memory(sc, "resilient", 5).trace)
    oracle = np.mean(run_memory(sc, "oracle", 5).trace)
    assert resilient <= 1.5 * oracle, (resilient, oracle)


def test_summary_matches_the_runs(cells, tmp_path):
    spec = BenchSpec(("sensing", "mixed"), ("resilient", "vanilla"), SEEDS, tmp_path)
    summary = json.loads(write_summary(spec, cells).read_text())
    cell = summary["scenarios"]["sensing"]["vanilla"]
    per_run = _mean_trace(cells, "sensing", "vanilla")
    assert cell["seeds"] == SEEDS
    assert cell["mean_trace"]["mean"] == pytest.approx(per_run.mean())
    assert cell["mean_trace"]["std"] == pytest.approx(per_run.std(ddof=1))
    for key in ("mean_mse", "final_trace", "sensing_attacks", "comm_attacks",
                "steps_in_zones", "mean_nees"):
        assert set(cell[key]) == {"mean", "std"}
    # vanilla drives through the sensing zone; the knowledge-using methods keep out of it
    assert cell["steps_in_zones"]["mean"] > summary["scenarios"]["sensing"]["oracle"][
        "steps_in_zones"]["mean"]


def test_run_stats_of_a_handmade_run():
    m = {"trace": [1.0, None, 3.0], "mse": [0.1, None, 0.3], "nees": [2.0, None, 4.0],
         "time_in_zones_steps": 7,
         "events": [{"step": 0, "robot": 0, "kind": "sensing_attack", "zone": "sensing0"},
                    {"step": 1, "robot": 1, "kind": "comm_attack", "zone": "comm0"},
                    {"step": 1, "robot": 0, "kind": "sensing_attack", "zone": "sensing0"},
                    {"step": 2, "robot": 0, "kind": "zone_known", "zone": "sensing0"}]}
    s = RunStats.of(m)
    assert (s.mean_trace, s.mean_mse, s.final_trace, s.mean_nees) == pytest.approx(
        (2.0, 0.2, 3.0, 3.0))
    assert (s.sensing_attacks, s.comm_attacks, s.steps_in_zones) == (2, 1, 7)


def test_is_complete(tmp_path):
    p = tmp_path / "metrics.json"
    assert not is_complete(p)
    p.write_text('{"steps": 300, "steps_completed": 120}')
    assert not is_complete(p)
    p.write_text('{"steps": 300, "steps_com')
    assert not is_complete(p)
    p.write_text('{"steps": 300, "steps_completed": 300}')
    assert is_complete(p)


def test_update_doc_keeps_the_prose(tmp_path):
    doc = tmp_path / "results.md"
    doc.write_text(f"# Results\n\nintro\n\n{DOC_BEGIN}\nold table\n{DOC_END}\n\nclosing words\n")
    update_doc(doc, "new table")
    text = doc.read_text()
    assert "intro" in text and "closing words" in text and "new table" in text
    assert "old table" not in text
    update_doc(doc, "new table")
    assert doc.read_text() == text
    doc.write_text("prose\n<!-- bench:begin -->\n<!-- bench:end -->\nend\n")
    update_doc(doc, "t")
    assert doc.read_text() == f"prose\n{DOC_BEGIN}\nt\n{DOC_END}\nend\n"


_COUNTS = re.compile(r"ran (\d+), skipped (\d+)")


def _bench_cmd(out: Path) -> list[str]:
    return [sys.executable, "-m", "rtt.cli", "bench", "sensing", "--seeds", "6", "--methods",
            "resilient,vanilla", "--steps", "150", "--jobs", "1", "--out", str(out)]


def test_ctrl_c_keeps_finished_runs_and_rerun_skips_them(tmp_path):
    total = 12
    proc = subprocess.Popen(_bench_cmd(tmp_path), env=_env(), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=ctrl_c_as_in_a_terminal)
    runs = tmp_path / "runs"
    deadline = time.monotonic() + 30
    while not list(runs.glob("*/*/*/metrics.json")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no run finished in 30 s"
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, (out, err)
    assert "interrupted" in out
    finished = {p: p.read_bytes() for p in runs.glob("*/*/*/metrics.json")}
    assert 1 <= len(finished) < total, "the interrupt came too late to test anything"
    assert all(is_complete(p) for p in finished)
    assert not list(runs.glob("**/*.tmp")), "a temp file survived the interrupt"
    assert not (tmp_path / "summary.json").exists()

    again = subprocess.run(_bench_cmd(tmp_path), env=_env(), cwd=ROOT, capture_output=True,
                           text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    ran, skipped = map(int, _COUNTS.search(again.stdout).groups())
    assert (ran, skipped) == (total - len(finished), len(finished))
    assert all(p.read_bytes() == b for p, b in finished.items()), "a finished run was redone"
    assert len(list(runs.glob("*/*/*/metrics.json"))) == total
    assert (tmp_path / "summary.json").exists()
    assert (tmp_path / "sensing_trace_mse.png").stat().st_size > 0


@pytest.mark.parametrize("option, value", [("filter", "iplf"), ("horizon", 3)])
def test_zenoh_transport_runs_rtt_run_and_matches_memory_with_the_option_asked(
        tmp_path, option, value):
    """--filter and --horizon reach every process of `rtt run`: a robot left on the
    scenario's filter or one-step planner would report other traces than the in-memory
    run with the option asked (lockstep equals memory with a horizon planner too)."""
    keys = [RunKey("sensing", "sensing", "resilient", 0)]
    results = {}
    for transport, v in (("zenoh", value), ("memory", value), ("memory", None)):
        spec = BenchSpec(("sensing",), ("resilient",), 1, tmp_path / f"{transport}-{v}",
                         jobs=1, transport=transport, steps=15, **{option: v})
        res = run_bench(spec)
        assert (res.ran, res.failed) == (1, []), res.failed
        results[transport, v] = json.loads(
            (run_dir(spec.out, keys[0]) / "metrics.json").read_text())
    assert results["zenoh", value]["trace"] == results["memory", value]["trace"]
    assert results["memory", value]["trace"] != results["memory", None]["trace"]
    assert results["zenoh", value]["steps_completed"] == 15


def test_bad_method_is_a_one_line_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "rtt.cli", "bench", "sensing", "--methods",
                        "resilient,bogus", "--out", str(tmp_path)], env=_env(), cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "bogus" in r.stderr and "Traceback" not in r.stderr


def test_a_rerun_with_another_horizon_is_refused_not_resumed_from_the_old_runs(tmp_path):
    """A run counts as done by its metrics.json, which does not say the horizon (or filter,
    steps, transport) it was made with: `--horizon 5` into a one-step bench's folder skipped
    every run and tabled the one-step numbers as N = 5."""
    cmd = [sys.executable, "-m", "rtt.cli", "bench", "sensing", "--seeds", "1", "--methods",
           "vanilla", "--steps", "20", "--jobs", "1", "--out", str(tmp_path)]
    first = subprocess.run(cmd, env=_env(), cwd=ROOT, capture_output=True, text=True,
                           timeout=300)
    assert first.returncode == 0, first.stderr
    metrics = tmp_path / "runs" / "sensing" / "vanilla" / "seed-0" / "metrics.json"
    kept = metrics.read_bytes()
    again = subprocess.run(cmd + ["--horizon", "2"], env=_env(), cwd=ROOT,
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 2
    assert again.stderr.count("\n") == 1 and "horizon None, not horizon 2" in again.stderr
    assert metrics.read_bytes() == kept
    same = subprocess.run(cmd, env=_env(), cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert same.returncode == 0 and "skipped 1" in same.stdout, same.stdout + same.stderr


@pytest.mark.skipif(not REPRODUCIBLE_FLOATS, reason="x86-64 only")
def test_bench_workers_use_the_same_kernels_on_every_x86_machine():
    """The same commit gave another docs/results.md table on an AVX-512 machine than on
    the AVX2 one it was made on (the runs are chaotic in a float's last bit): a bench
    worker's numpy must dispatch no further than AVX2, whatever the CPU, while the bench
    process itself keeps its environment."""
    features = ("sorted(k for k, v in __import__('numpy._core._multiarray_umath',"
                " fromlist=['_']).__cpu_features__.items() if v)")
    before = {k: os.environ.get(k) for k in REPRODUCIBLE_FLOATS}
    pool = worker_pool(1)
    try:
        on = set(pool.apply(eval, (features,)))
        blas = pool.apply(eval, ("__import__('os').environ.get('OPENBLAS_CORETYPE')",))
    finally:
        pool.terminate()
        pool.join()
    assert not on & {"X86_V4", "AVX512_ICL", "AVX512_SPR"}, on  # numpy's dispatch targets
    assert blas == "Haswell"
    assert {k: os.environ.get(k) for k in REPRODUCIBLE_FLOATS} == before
