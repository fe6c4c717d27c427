"""Motion capture in flight (hardware.mocap, hardware.sim_mocap): external position over
CRTP moves the simulated drone's estimate; a dropout makes the gateway hold the drone, then
land it, and its report says so; the `motioncapture` package's mock system feeds the same
path. Real cflib, the real gateway, Zenoh on loopback; times on the simulated drone's
clock."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from cfsim_util import link, send  # noqa: F401 - the fixture
from hardware import messages as hm
from hardware.channel import HwChannel
from hardware.crazyflie_backend import CrazyflieBackend
from hardware.mocap import Body, MocapConfig, MocapConfigError, MocapReader
from hardware.sim_mocap import Dropout
from hardware.target_truth import MocapTruth
from hardware.testing import flight_rig, wait_until
from tracking.scenario import load_scenario

SC = load_scenario("sensing")
STARTS = [tuple(r.start) for r in SC.robots]
BOUNDS = SC.bounds.as_tuple()


def test_extpos_sets_the_estimate_and_a_malformed_one_is_dropped(link):  # noqa: F811
    d, lk = link
    send(lk, 6, 0, struct.pack("<fff", 0.3, -0.2, 0.01))
    assert wait_until(lambda: d.snapshot()["extpos_age"] is not None, 2)
    est = d.snapshot()["estimate"]
    assert est == pytest.approx([0.3, -0.2, 0.01], abs=1e-6)
    assert d.snapshot()["position"] == pytest.approx([0.0, 0.0, 0.0])  # the truth is unmoved
    send(lk, 6, 1, struct.pack("<B7f", 8, 0.5, 0.5, 0.0, 0, 0, 0, 1))  # extpose
    assert wait_until(lambda: d.snapshot()["estimate"][0] == pytest.approx(0.5), 2)
    before = d.dropped
    send(lk, 6, 0, struct.pack("<ff", 1.0, 1.0))  # short
    send(lk, 6, 0, struct.pack("<fff", float("nan"), 0, 0))
    assert wait_until(lambda: d.dropped == before + 2, 2)
    assert d.snapshot()["estimate"][0] == pytest.approx(0.5)


def test_mocap_config_is_checked(tmp_path):
    from pathlib import Path

    example = MocapConfig.load(str(Path(__file__).parent.parent / "deploy" / "mocap.yaml"))
    example.check_robots([0, 1])
    assert example.drones == {0: "cf0", 1: "cf1"} and len(example.targets) == 4
    with pytest.raises(MocapConfigError, match="unknown keys"):
        MocapConfig.from_dict({"type": "vicon", "drone": {0: "cf0"}})
    with pytest.raises(MocapConfigError, match="used twice"):
        MocapConfig.from_dict({"type": "vicon", "drones": {0: "a"}, "targets": ["a"]})
    with pytest.raises(MocapConfigError, match="not flown by this gateway"):
        MocapConfig.from_dict({"type": "vicon", "drones": {5: "cf5"}}).check_robots([0, 1])
    with pytest.raises(ValueError, match="ROBOT:AFTER_S:DURATION_S"):
        Dropout.parse("0:1")
    bad = tmp_path / "mocap.yaml"
    bad.write_text("type: vicon\ndrones: {0: cf0\n")  # a YAML error escaped as a traceback
    with pytest.raises(MocapConfigError, match="not valid YAML: line"):
        MocapConfig.load(str(bad))


def test_flight_on_mocap_then_a_1s_dropout_holds_then_lands():
    """Robot 0 flies on the sim's mocap stream; 1.5 s into its streamed flight its body
    leaves the frames for 1 s: the gateway holds it at 0.2 s and lands it at 0.5 s."""
    drop = Dropout(0, 1.5, 1.0)
    with flight_rig(STARTS[:1], bounds=BOUNDS, sim_mocap={"dropouts": [drop]}) as rig:
        cf = rig.fleet.drones[0]
        a = CrazyflieBackend(SC, 0, 0, rig.client_settings(), rig.run, start_timeout=10)
        try:
            for _ in range(12):
                a.pose()
                a.apply(np.array([0.3, 0.0]))
            moved = a.pose()
            began = cf.first_event("ll_start")
            # The estimate is the mocap's: the drone flew where the agent asked.
            assert moved[0] == pytest.approx(STARTS[0][0] + 12 * SC.dt * 0.3, abs=0.03)
            # Without extpos the estimate dead-reckons: at the land command (0.5 s into the
            # dropout) it has drifted DRIFT_ACC·0.5²/2 ≈ 1.2 cm from the truth, and the
            # drone, holding its estimate still, has slid the other way.
            assert wait_until(lambda: cf.first_event("land") is not None, 10)
            snap = cf.snapshot()
            drift = snap["estimate"][0] - snap["position"][0]
            assert wait_until(lambda: cf.first_event("landed") is not None, 10)
            deadline = time.monotonic() + 10  # a drone that never lands fails, not hangs
            while a.state is not None and a.state.flight != "landed":
                assert time.monotonic() < deadline, a.state
                a.pose(), a.apply(np.array([0.3, 0.0]))  # the robot goes on; nothing flies
        finally:
            a.close()
        stats = rig.mocap.stats()["cf0"]
        report = rig.gateway.report()
    lost = began + drop.after_s
    landing = cf.first_event("land")
    t_last_sp = max(t for t in cf.setpoint_times if t < landing)
    print(f"setpoints stop {t_last_sp - lost:.3f} s, land {landing - lost:.3f} s after the "
          f"dropout began; extpos {stats}")
    # Hold: the setpoints go on at one place (the drone holds), then the land command.
    held = [p for p in cf.path if lost + 0.25 <= p[0] <= landing]
    assert np.ptp([p[1] for p in held]) < 0.06  # held in x (dead-reckoning drift ≤ 5 cm)
    assert 0.45 <= landing - lost <= 0.7
    assert 0.008 < drift < 0.03, drift
    r = report["drones"]["0"]
    assert [d["action"] for d in r["mocap_dropouts"]] == ["land"]
    d = r["mocap_dropouts"][0]
    assert d["during"] == "flying" and d["duration_s"] == pytest.approx(1.0, abs=0.1)
    assert [h[1] for h in r["history"]][-3:] == ["hover", "landing", "landed"]
    # One extpos per 100 Hz frame, but none for the 1 s the body was out of the frames.
    assert r["extpos_sent"] > 100 and stats["max_gap_s"] == pytest.approx(1.0, abs=0.05)
    assert stats["latency_ms_median"] < 20


def test_motioncapture_mock_feeds_extpos_and_targets():
    """The `motioncapture` package (MotionCaptureSource) with its mock system (fixed
    bodies): the drone's body 4 cm from where the sim drone lies moves its estimate there;
    the target bodies reach the robots as a TargetFeed and the world as its truth; a body
    nobody named is ignored."""
    pytest.importorskip("motioncapture")
    x, y = STARTS[0]
    cfg = MocapConfig.from_dict({
        "type": "mock", "drones": {0: "cf0"}, "targets": ["t0", "t1"],
        "options": {"frequency": "100", "rigid_bodies":
                    f"cf0({x + 0.04},{y},0.0,1,0,0,0);t0(1.5,2.5,0,1,0,0,0);"
                    "t1(-1,0.5,0,1,0,0,0);wand(0,0,0,1,0,0,0)"}})
    with flight_rig(STARTS[:1], bounds=BOUNDS, mocap=cfg) as rig:
        watch = HwChannel(rig.client_settings(), rig.run, "watcher").open()
        try:
            watch.subscribe(hm.targets_key(rig.run))
            got = None
            for _ in range(50):
                item = watch.recv(0.1)
                if item is not None and isinstance(item[1], hm.TargetFeed):
                    got = item[1]
                    break
        finally:
            watch.close()
        # The world's truth on a hardware run (rtt world --targets-from-mocap) is this feed;
        # a world whose scenario has another number of targets ignores it, and counts it.
        truth, other = (MocapTruth(rig.client_settings(), rig.run, n) for n in (2, 3))
        try:
            assert wait_until(lambda: truth.latest() is not None and other.wrong_size > 0, 5)
            real = truth.latest()
            assert other.latest() is None
        finally:
            truth.close(), other.close()
        assert real.tolist() == [[1.5, 2.5], [-1.0, 0.5]]
        cf = rig.fleet.drones[0]
        assert wait_until(lambda: cf.snapshot()["extpos_age"] is not None, 5)
        assert cf.snapshot()["estimate"][0] == pytest.approx(x + 0.04, abs=1e-5)
        assert wait_until(lambda: rig.gateway.drones[0].pos is not None
                          and abs(rig.gateway.drones[0].pos[0] - (x + 0.04)) < 1e-3, 5)
        report = rig.gateway.report()
    assert got is not None and got.positions == [[1.5, 2.5], [-1.0, 0.5]]
    assert report["mocap"]["unknown_bodies"] == ["wand"] and report["mocap"]["frames"] > 10


def test_reader_drops_non_finite_bodies():
    import queue
    import threading

    class Src:
        n = 0

        def next_frame(self, timeout):
            self.n += 1
            if self.n > 2:
                stop.set()
                return None
            return {"a": Body((0.0, float("nan"), 0.0)), "b": Body((1.0, 2.0, 3.0))}

    stop, q = threading.Event(), queue.Queue()
    r = MocapReader(Src(), q, stop)
    r._run()
    frames = [q.get_nowait()[2] for _ in range(q.qsize())]
    assert [set(f) for f in frames] == [{"b"}, {"b"}] and r.bad_bodies == 2


def test_rtt_run_reports_a_mocap_dropout(tmp_path):
    """`rtt run --backend crazyflie-sim --mocap-dropout 0:1.5:1`: robot 0 lands, robot 1
    flies the run out, and both the end line and metrics.json say what happened."""
    import json
    import os
    import subprocess
    import sys

    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "rtt.cli", "run", "sensing", "--backend",
                           "crazyflie-sim", "--steps", "40", "--seed", "0", "--out", str(out),
                           "--quiet", "--no-report", "--mocap-dropout", "0:1.5:1"],
                          capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    line = proc.stdout.strip().splitlines()[-1]
    print(line)
    assert line.startswith("flight: robot 0: mocap lost at ")
    assert "while flying -> land, landed (mocap lost for 0.50 s)" in line
    hw = json.loads((out / "metrics.json").read_text())["hardware"]
    (d0,) = hw["drones"]["0"]["mocap_dropouts"]
    assert d0["action"] == "land" and d0["duration_s"] == pytest.approx(1.0, abs=0.1)
    assert hw["drones"]["1"]["mocap_dropouts"] == []
    assert [h[1] for h in hw["drones"]["1"]["history"]][-2:] == ["landing", "landed"]


def test_no_take_off_without_the_drones_body():
    """A body name in the config that the system never shows: the drone is refused its
    take-off, with the name in the one line that says why."""
    pytest.importorskip("motioncapture")
    from hardware.crazyflie_backend import DroneUnavailable

    cfg = MocapConfig.from_dict({"type": "mock", "drones": {0: "ghost"},
                                 "options": {"rigid_bodies": "cf0(0,0,0,1,0,0,0)"}})
    with flight_rig(STARTS[:1], bounds=BOUNDS, mocap=cfg) as rig:
        with pytest.raises(DroneUnavailable, match="no motion capture of its body 'ghost'"):
            CrazyflieBackend(SC, 0, 0, rig.client_settings(), rig.run, start_timeout=10)
        assert not rig.fleet.drones[0].snapshot()["motors"]
