"""`rtt run sensing --backend crazyflie-sim`: robot processes → gateway → real cflib → simulated
Crazyflies, end to end, compared with the simulator's run of the same scenario and seed. The
drones fly on the simulated motion capture (their estimate is the extpos they are sent)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from rtt.memory_run import run_memory
from tracking.scenario import load_scenario

STEPS = 100
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1")


def _logs(out) -> str:
    d = out / "logs"
    return "".join(f"\n--- {p.name}\n{p.read_text()[-2000:]}" for p in sorted(d.glob("*.log")))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("cfsim")
    proc = subprocess.run([sys.executable, "-m", "rtt.cli", "run", "sensing", "--backend",
                           "crazyflie-sim", "--steps", str(STEPS), "--seed", "0", "--out",
                           str(out), "--quiet", "--no-report"], capture_output=True, text=True,
                          timeout=180, env=ENV)
    assert proc.returncode == 0, proc.stdout + proc.stderr + _logs(out)
    return out


def test_metrics_close_to_the_simulator(flight):
    got = json.loads((flight / "metrics.json").read_text())
    # The in-memory run: the same values as `rtt run` with the sim backend in lockstep
    # (tests/test_runtime.py checks that), without starting processes.
    ref = run_memory(load_scenario("sensing"), "resilient", 0, STEPS).to_dict()
    assert got["steps_completed"] == STEPS
    tr, tr0 = np.array(got["trace"], float), np.array(ref["trace"], float)
    mse, mse0 = np.array(got["mse"], float), np.array(ref["mse"], float)
    print(f"mean trace {tr.mean():.4f} vs {tr0.mean():.4f}; mean mse {mse.mean():.4f} vs "
          f"{mse0.mean():.4f}; max |Δtrace| {np.abs(tr - tr0).max():.4f}")
    # The same sensor noise stream, the same plans' inputs up to the drone's position error
    # (≤ 1.5 cm settle tolerance, the reference held 0.1 m inside the box): the covariance
    # depends only on where the robots measured from, so it stays within a few percent;
    # the error also carries that position difference into every noise sample's scale.
    # Per step: 0.007–0.009 in three runs on qrqp; 0.007–0.022 in seven on qpOASES, whose
    # hot start makes a solve depend on the QPs before it, so a centimetre moves more.
    assert tr.mean() == pytest.approx(tr0.mean(), rel=0.05)
    assert np.abs(tr - tr0).max() < 0.03
    assert mse.mean() == pytest.approx(mse0.mean(), rel=0.25)


def test_setpoint_stream_during_the_run(flight):
    stats = json.loads((flight / "logs" / "cfsim-stats.json").read_text())
    assert len(stats) == 2
    for name, s in stats.items():
        print(name, {k: v for k, v in s.items() if k != "events"})
        kinds = [e[1] for e in s["events"]]
        assert kinds[:3] == ["motors_on", "takeoff", "ll_start"], kinds
        assert "landed" in kinds and "crash" not in kinds and "watchdog_cut" not in kinds
        assert s["windows"] == 1 and s["span_s"] > STEPS * 0.1
        assert s["rate_hz"] >= 10.0
        # Stamped by the kernel on arrival, so a starved simulator cannot inflate them. The
        # strict bound (200 ms) is asserted in test_hardware_flight, where the gateway runs
        # alone; here seven processes share the machine, and on a loaded 2-core box the
        # gateway itself was measured up to 234 ms late during start-up, so this run is held
        # to: 99 % of gaps under 200 ms, none near the firmware's 500 ms levelling.
        assert s["p99_gap_s"] < 0.2
        assert s["max_gap_s"] < 0.4


def test_the_drones_flew_on_motion_capture(flight):
    """Every drone was sent its mocap position as extpos all along (the sim's estimate is
    what it was sent), with no dropout, and the run's metrics.json says so."""
    hw = json.loads((flight / "metrics.json").read_text())["hardware"]
    stats = json.loads((flight / "logs" / "cfsim-stats.json").read_text())
    for robot, d in hw["drones"].items():
        m = stats[f"cf{robot}"]["mocap"]
        print(robot, d["extpos_sent"], m)
        assert d["mocap_dropouts"] == [] and d["flight"] == "landed"
        assert d["extpos_sent"] > 100 * STEPS * 0.1 * 0.8  # ~100 Hz over the run
        assert m["matched"] >= 0.99 * m["extpos"] and m["max_gap_s"] < 0.25


def test_no_process_outlives_the_run(flight):
    pids = json.loads((flight / "pids.json").read_text())
    for pid in [pids["world"], pids["gateway"], pids["cfsim"], *pids["robots"].values()]:
        assert not _alive(pid), pid
    assert "Traceback" not in (flight / "logs" / "gateway.log").read_text()
