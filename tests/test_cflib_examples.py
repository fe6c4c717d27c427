"""Bitcraze's own cflib example scripts, unmodified but for the URI, flown against simulated
Crazyflies (hardware.crazyflie_sim, in this process on free UDP ports): each must exit 0,
and where it flies, the simulated drone's path must be what the script asked for.

The scripts come from cflib's source distribution on PyPI (examples/ is not in the wheel):
the installed version's sdist, and 0.1.31's for the swarm high-level-commander example
(the last release whose sdist ships examples/swarm/). They are downloaded once into
$RTT_CACHE_DIR/cflib-sdist (default ~/.cache/rtt/cflib-sdist); with no network the tests
skip, saying so. The URI: scripts that read it through `uri_helper.uri_from_env` get
CFLIB_URI; the swarm scripts' URI literals are rewritten in a temporary copy. All scripts
run at once (each against its own drones): most of their time is their own sleeps. cflib
0.1.34's `cflib.crtp.init_drivers()`, which every script calls, always registers the UDP
driver (after the radio and USB ones), so `udp://` URIs need nothing more.
"""

from __future__ import annotations

import math
import os
import re
import runpy
import subprocess
import sys
import tarfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from hardware.crazyflie_sim import SimFleet

CFLIB = "0.1.34"
CFLIB_SWARM = "0.1.31"
TIMEOUT_S = 150
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")


@dataclass
class Example:
    path: str  # inside the sdist's examples/
    version: str = CFLIB
    drones: int = 1
    decks: tuple = ()
    expect: tuple = ()  # strings its output must contain
    starts: list = field(default_factory=list)


EXAMPLES = {
    "basiclog": Example("logging/basiclog.py", expect=("stabilizer.roll", "pm.vbat")),
    "basiclog_sync": Example("logging/basiclog_sync.py", expect=("'stabilizer.yaw'",)),
    "basicparam": Example("parameters/basicparam.py",
                          expect=("Have fetched all parameter values",
                                  "Read back: pid_attitude.pitch_kd=0.1234")),
    "sbs_connect_log_param": Example("step-by-step/sbs_connect_log_param.py"),
    "persistent_params": Example("parameters/persistent_params.py",
                                 expect=("Persisted ring.effect!", "Cleared ring.effect!")),
    "autonomous_sequence": Example("autonomy/autonomous_sequence.py"),
    "motion_commander_demo": Example("autonomy/motion_commander_demo.py"),
    "sbs_motion_commander": Example("step-by-step/sbs_motion_commander.py", decks=("bcFlow2",),
                                    expect=("Deck is attached!",)),
    "sbs_swarm": Example("step-by-step/sbs_swarm.py", drones=4,
                         starts=[(0, 0), (1.5, 0), (0, 1.5), (1.5, 1.5)]),
    "autonomous_sequence_high_level": Example("autonomy/autonomous_sequence_high_level.py"),
    "hl_commander_swarm": Example("swarm/hl_commander_swarm.py", version=CFLIB_SWARM,
                                  drones=2, starts=[(0, 0), (2, 0)]),
}


def _cache() -> Path:
    root = os.environ.get("RTT_CACHE_DIR")
    return (Path(root) if root else Path.home() / ".cache" / "rtt") / "cflib-sdist"


def _sdist(version: str) -> Path:
    """The unpacked sdist of cflib `version`, downloaded on first use."""
    cache = _cache()
    tree = cache / f"cflib-{version}"
    if (tree / "examples").is_dir():
        return tree
    cache.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary",
                           ":all:", "--disable-pip-version-check", "-d", str(cache),
                           f"cflib=={version}"], capture_output=True, text=True, timeout=300)
    archive = cache / f"cflib-{version}.tar.gz"
    if proc.returncode != 0 or not archive.exists():
        pytest.skip(f"cannot download cflib {version}'s sdist from PyPI (no network?): "
                    f"{proc.stderr.strip()[-300:]}")
    with tarfile.open(archive) as tar:
        tar.extractall(cache, filter="data")
    return tree


@dataclass
class Run:
    name: str
    fleet: SimFleet
    proc: subprocess.Popen
    out: Path
    started: float
    code: int | None = None
    output: str = ""
    elapsed: float = 0.0


def _launch(name: str, ex: Example, tmp: Path) -> Run:
    src = _sdist(ex.version) / "examples" / ex.path
    starts = ex.starts or [(0.0, 0.0)] * ex.drones
    fleet = SimFleet(starts, decks=ex.decks).__enter__()
    cwd = tmp / name
    cwd.mkdir()
    env = dict(ENV, CFLIB_URI=fleet.uris[0])
    script = src
    text = src.read_text()
    if "uri_from_env" not in text:  # the swarms: their URI literals, in order, nothing else
        uris = iter(fleet.uris)
        text = re.sub(r"'radio://[^']*'", lambda m: repr(next(uris)), text)
        script = cwd / src.name
        script.write_text(text)
    out = cwd / "output.txt"
    with out.open("w") as f:
        proc = subprocess.Popen([sys.executable, str(script)], cwd=cwd, env=env, stdout=f,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    return Run(name, fleet, proc, out, time.monotonic())


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    for version in {e.version for e in EXAMPLES.values()}:
        _sdist(version)
    tmp = tmp_path_factory.mktemp("cflib-examples")
    started = [_launch(name, ex, tmp) for name, ex in EXAMPLES.items()]
    done = {}
    try:
        for r in started:
            left = TIMEOUT_S - (time.monotonic() - r.started)
            try:
                r.code = r.proc.wait(max(1.0, left))
            except subprocess.TimeoutExpired:
                r.proc.kill()
                r.proc.wait()
                r.code = None
            r.elapsed = time.monotonic() - r.started
            r.output = r.out.read_text()
            done[r.name] = r
        yield done
    finally:
        for r in started:
            if r.proc.poll() is None:
                r.proc.kill()
                r.proc.wait()
            r.fleet.__exit__(None, None, None)


def path(drone, after: float = -math.inf) -> np.ndarray:
    """The flown path as rows (t, x, y, z, yaw)."""
    return np.array([p for p in drone.path if p[0] >= after])


def event_time(drone, kind: str, nth: int = 0) -> float:
    return [t for t, k, _ in drone.events if k == kind][nth]


@pytest.mark.parametrize("name", list(EXAMPLES))
def test_bitcraze_example_exits_0_against_the_sim(runs, name):
    r = runs[name]
    print(f"{name}: exit {r.code} after {r.elapsed:.1f} s\n{r.output[-1500:]}")
    assert r.code == 0, f"{name} exited {r.code}:\n{r.output[-3000:]}"
    for s in EXAMPLES[name].expect:
        assert s in r.output, s
    for d in r.fleet.drones:
        assert d.dropped == 0, f"{d.name} dropped {d.dropped} malformed packets"
        assert not d.crashed and not d.locked, d.events


def test_param_write_reads_back_with_its_type(runs):
    """basicparam: pid_attitude.pitch_kd is a float the firmware stores as float32."""
    d = runs["basicparam"].fleet.drones[0]
    assert d.params.get("pid_attitude.pitch_kd") == pytest.approx(0.1234, abs=1e-7)
    writes = runs["sbs_connect_log_param"].fleet.drones[0].params.writes
    assert writes == [("stabilizer.estimator", 2), ("stabilizer.estimator", 1)]


def test_autonomous_sequence_visits_each_waypoint_at_capped_speed(runs):
    d = runs["autonomous_sequence"].fleet.drones[0]
    pts = path(d)
    ex_path = _sdist(CFLIB) / "examples" / EXAMPLES["autonomous_sequence"].path
    sequence = runpy.run_path(str(ex_path), run_name="example")["sequence"]
    for x, y, z, _ in sequence[1:-1]:
        dist = np.linalg.norm(pts[:, 1:4] - [x, y, z], axis=1)
        assert dist.min() < 0.02, (x, y, z, dist.min())
    # The firmware's position controller caps each axis at posCtlPid.xVelMax (1 m/s) × 1.1.
    flying = pts[pts[:, 3] > 0.45]
    v = np.diff(flying[:, 1:4], axis=0) / np.diff(flying[:, 0])[:, None]
    assert np.abs(v).max() <= 1.1 * 1.01, np.abs(v).max()
    assert np.abs(v).max() > 1.0  # the 0.8 m steps are flown at the cap
    assert d.first_event("motors_off") is not None and pts[-1, 3] < 0.05
    # What it printed from its kalman.stateX/Y/Z log block: live, up to the 1.2 m waypoints.
    printed = [tuple(map(float, m)) for m in re.findall(
        r"pos: \(([-\d.e]+), ([-\d.e]+), ([-\d.e]+)\)", runs["autonomous_sequence"].output)]
    assert len(printed) > 40 and max(z for _, _, z in printed) == pytest.approx(1.2, abs=0.02)


def _turns(pts: np.ndarray, min_rate=math.radians(10)):
    """Runs of steady turning: (first index, last index, yaw change in rad)."""
    yaw = np.unwrap(pts[:, 4])
    rate = np.gradient(yaw, pts[:, 0])
    turning = np.abs(rate) > min_rate
    out, i = [], 0
    while i < len(pts):
        if turning[i]:
            j = i
            while j + 1 < len(pts) and turning[j + 1] and np.sign(rate[j + 1]) == np.sign(rate[i]):
                j += 1
            out.append((i, j, yaw[j] - yaw[i]))
            i = j + 1
        else:
            i += 1
    return [t for t in out if abs(t[2]) > math.radians(20)]


def test_circle_right_is_a_circle_and_turn_left_turns(runs):
    """motion_commander_demo: circle_right(0.5, 0.5 m/s, 180°) is flown as a clockwise half
    circle of radius 0.5 m to the drone's right (body-frame velocity and yaw rate honoured),
    then turn_left(90) turns on the spot."""
    d = runs["motion_commander_demo"].fleet.drones[0]
    pts = path(d)
    turns = _turns(pts)
    assert len(turns) == 2, [(round(math.degrees(t[2])), t[0], t[1]) for t in turns]
    (a, b, dyaw), (c, e, dyaw2) = turns
    # ±15°: the script ends each motion after its own sleep, late by its scheduling.
    assert math.degrees(dyaw) == pytest.approx(-180, abs=15)
    heading = pts[a, 4]
    right = np.array([math.sin(heading), -math.cos(heading)])
    center = pts[a, 1:3] + 0.5 * right
    radius = np.linalg.norm(pts[a:b + 1, 1:3] - center, axis=1)
    assert np.abs(radius - 0.5).max() < 0.05, radius
    # ...and it went round it as far as it turned: the heading stays on the tangent.
    c_, s_ = math.cos(dyaw), math.sin(dyaw)
    arm = pts[a, 1:3] - center
    assert np.linalg.norm(pts[b, 1:3] - center - [c_ * arm[0] - s_ * arm[1],
                                                  s_ * arm[0] + c_ * arm[1]]) < 0.06
    assert math.degrees(dyaw2) == pytest.approx(90, abs=15)
    assert np.linalg.norm(pts[e, 1:3] - pts[c, 1:3]) < 0.03
    # Then, facing -y: move_distance(-1, 0, 0.5) backs up along +y to y = 0, and
    # start_left(0.5 m/s) for about 1 s drifts along +x: body-frame moves after the turn.
    assert pts[-1, 2] == pytest.approx(0.0, abs=0.05)
    assert 0.3 < pts[-1, 1] < 0.8


def test_motion_commander_takes_off_to_its_height_with_a_flow_deck(runs):
    d = runs["sbs_motion_commander"].fleet.drones[0]
    z = path(d)[:, 3]
    assert z.max() == pytest.approx(0.5, abs=0.03)
    assert z[-1] < 0.05


def test_high_level_trajectory_follows_the_uploaded_polynomials(runs):
    """autonomous_sequence_high_level: the figure 8 uploaded to the trajectory memory is flown
    relative to the take-off point, as its poly4d pieces say (evaluated here with numpy)."""
    d = runs["autonomous_sequence_high_level"].fleet.drones[0]
    ex_path = _sdist(CFLIB) / "examples" / EXAMPLES["autonomous_sequence_high_level"].path
    figure8 = runpy.run_path(str(ex_path), run_name="example")["figure8"]
    assert d.mem.writes > 0 and 1 in d.traj.definitions
    t0 = event_time(d, "trajectory")
    pts = path(d, t0)
    origin = pts[0, 1:4]
    assert origin[2] == pytest.approx(1.0, abs=0.02)  # takeoff(1.0, 2.0) finished
    start = 0.0
    worst = 0.0
    for row in figure8:
        dur = row[0]
        for s in np.linspace(0, dur, 5):
            want = origin + [P.polyval(s, row[1 + 8 * k:9 + 8 * k]) for k in range(3)] - \
                [P.polyval(0, figure8[0][1 + 8 * k:9 + 8 * k]) for k in range(3)]
            i = np.searchsorted(pts[:, 0], t0 + start + s)
            if i < len(pts):
                worst = max(worst, float(np.linalg.norm(pts[i, 1:4] - want)))
        start += dur
    assert worst < 0.06, worst
    span = pts[pts[:, 0] < t0 + start]
    assert np.ptp(span[:, 1]) > 1.5  # it really flew the figure, not a hover


def _relative_goals(start, z, moves):
    p = np.array([*start, z], float)
    out = []
    for m in moves:
        p = p + m
        out.append(p.copy())
    return out


def _landed(d) -> bool:
    """On the ground with the motors off (land, then stop: the plan's end and the stop
    command race, so not necessarily by the plan's own end)."""
    return not d.motors and d.p[2] < 0.03 and d.first_event("land") is not None


def test_swarm_go_tos_reach_their_relative_goals(runs):
    ex_path = _sdist(CFLIB) / "examples" / EXAMPLES["sbs_swarm"].path
    ns = runpy.run_path(str(ex_path), run_name="example")
    sequences = [ns[f"sequence{i}"] for i in range(4)]
    for d, start, seq in zip(runs["sbs_swarm"].fleet.drones, EXAMPLES["sbs_swarm"].starts,
                             sequences):
        pts = path(d)
        for goal in _relative_goals(start, 1.0, [s[:3] for s in seq]):
            assert np.linalg.norm(pts[:, 1:4] - goal, axis=1).min() < 0.03, (d.name, goal)
        assert _landed(d)
        assert d.params.get("led.bitmask") == 0 and ("led.bitmask", 255) in d.params.writes
    box = [(1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0)]
    for d, start in zip(runs["hl_commander_swarm"].fleet.drones,
                        EXAMPLES["hl_commander_swarm"].starts):
        pts = path(d)
        for goal in _relative_goals(start, 1.0, box):
            assert np.linalg.norm(pts[:, 1:4] - goal, axis=1).min() < 0.03, (d.name, goal)
        assert _landed(d)


def test_sys_test_link_latency_and_bandwidth_lose_no_packet(tmp_path):
    """cflib's sys_test link tests (echo latency; bandwidth: 1000 back-to-back echoes, each
    answered in order) against the sim, their 'usb://0' literal pointed at it."""
    src = _sdist(CFLIB) / "sys_test" / "single_cf_grounded"
    with SimFleet([(0.0, 0.0)]) as fleet:
        d = fleet.drones[0]
        for f in ("single_cf_grounded.py", "test_link.py"):
            (tmp_path / f).write_text((src / f).read_text().replace("'usb://0'", repr(d.uri)))
        proc = subprocess.run([sys.executable, "-m", "unittest", "-v", "test_link"],
                              cwd=tmp_path, env=dict(ENV, CFLIB_URI=d.uri), text=True,
                              capture_output=True, timeout=120)
        print(proc.stdout[-2000:], proc.stderr[-2000:])
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "Ran 4 tests" in proc.stderr
        assert d.echoes == 4 * 1000 and d.rx_overflow == 0
