"""Rerun recording: ellipse math, one recording from many processes, dead viewers, replay."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import viz
from viz.recording import Recorder

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", RTT_RERUN_STRICT="1",
           PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
ENV.pop("RERUN", None)

# One process of a fake run: the world or robot<i>, STEPS steps through the viz API.
CHILD = r"""
import sys
import numpy as np
from tracking.events import Event
from tracking.scenario import load_scenario
import viz

who, steps = sys.argv[1], int(sys.argv[2])
sc = load_scenario("mixed")
zones = viz.zone_table(sc)
rec = viz.Recorder.from_env(who, zones=zones, primary=(who == "world"))
assert rec.enabled
n = len(sc.targets)
truth = np.array([t.start for t in sc.targets], float)
vel = np.array([t.velocity for t in sc.targets], float)
for k in range(steps):
    t = k * sc.dt
    truth = truth + vel * sc.dt
    covs = np.repeat(np.diag([0.04, 0.01])[None], n, 0)
    if who == "world":
        if k == 0:
            rec.static_scene(sc.bounds, zones, title="fake mixed")
        pos = {r.id: np.array(r.start) + [0.02 * k, 0.0] for r in sc.robots}
        rec.world_step(k, t, truth, [[0, 1]] if k < steps // 2 else [[0], [1]],
                       {"trace": 1.0 + 0.5 * k, "mse": 1.0 / (k + 1), "nees": 2.0},
                       positions=pos, team_means=truth + 0.05, team_covs=covs)
        if k == 7:
            rec.events(k, t, [{"step": k, "robot": 1, "kind": "fault", "fault": "cut"}])
    else:
        i = int(who[len("robot"):])
        p = np.array(sc.robots[i].start) + [0.02 * k, 0.0]
        mode = "nominal" if k < 5 else ("sensing_attacked" if i == 0 else "jammed")
        known = (["sensing0"] if i == 0 else ["comm0"]) if k >= 5 else []
        rec.robot_step(k, t, i, p, mode, truth + 0.05, covs, solve_ms=3.0 + i,
                       plan_age=k % 3, known_zones=known,
                       is_coordinator=(i == 0 or k >= 5))
        if k == 5:
            kind, zone = ("sensing_attack", "sensing0") if i == 0 else ("comm_attack", "comm0")
            rec.events(k, t, [Event(k, i, kind, zone), Event(k, i, "zone_known", zone)])
rec.close()
"""


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------------------------------
def test_ellipse_of_rotated_covariance_follows_eigenvectors():
    th = 0.7
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    cov = rot @ np.diag([0.09, 0.01]) @ rot.T  # σ = 0.3 along rot[:,0], 0.1 along rot[:,1]
    mean = np.array([1.0, -2.0])
    half, vecs = viz.ellipse_axes(cov, 2.0)
    assert half == pytest.approx([0.6, 0.2])
    assert abs(vecs[:, 0] @ rot[:, 0]) == pytest.approx(1.0)
    assert abs(vecs[:, 1] @ rot[:, 1]) == pytest.approx(1.0)
    for pts in (viz.ellipse_polyline(mean, cov, 2.0, 720),
                viz.ellipse_polylines([mean], [cov], 2.0, 720)[0]):
        d = pts - mean
        # every point lies on the 2σ contour …
        assert np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d) == pytest.approx(4.0)
        # … and the farthest and nearest points lie along the eigenvectors, 2σ out
        far, near = d[np.argmax(np.hypot(*d.T))], d[np.argmin(np.hypot(*d.T))]
        assert np.hypot(*far) == pytest.approx(0.6, abs=1e-4)
        assert np.hypot(*near) == pytest.approx(0.2, abs=1e-4)
        assert abs(far @ rot[:, 0]) / np.hypot(*far) == pytest.approx(1.0, abs=1e-5)
        assert abs(near @ rot[:, 1]) / np.hypot(*near) == pytest.approx(1.0, abs=1e-5)
        assert np.allclose(pts[0], pts[-1])  # closed


def test_off_costs_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("RERUN", "off")
    env = viz.launch_env(tmp_path, "file")
    assert env == {"RTT_RERUN": "off"}
    rec = Recorder.from_env("robot0", env=env)
    assert not rec.enabled
    for k in range(100):
        rec.robot_step(k, 0.1 * k, 0, (0.0, 0.0), "nominal")
    rec.close()
    assert viz.finish(tmp_path) is None
    assert not list(tmp_path.rglob("*.rrd"))


def test_processes_share_one_recording(tmp_path):
    env = dict(ENV, **viz.launch_env(tmp_path, "file"))
    steps = 40
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, who, str(steps)], env=env,
                              stderr=subprocess.PIPE, text=True)
             for who in ("world", "robot0", "robot1")]
    for p in procs:
        _, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
    assert sorted(f.name for f in (tmp_path / ".rerun-spool").iterdir()) == [
        "robot0.rrd", "robot1.rrd", "world.rrd"]
    rrd = viz.finish(tmp_path)
    assert rrd == tmp_path / "run.rrd" and rrd.stat().st_size > 0
    assert not (tmp_path / ".rerun-spool").exists()

    s = viz.read_summary(rrd)
    assert s["recordings"] == [("rtt", env["RTT_RERUN_RECORDING"])]
    assert s["blueprints"] == 1
    ents = set(s["entities"])
    for e in ("world/robots/robot0", "world/robots/robot1", "world/targets/target0",
              "world/targets/target1", "world/zones_known/robot0/sensing0/fill",
              "world/zones_known/robot1/comm0/fill", "world/zones_truth/sensing2/outline",
              "world/team_estimate/ellipses", "world/attacks/robot0/sensing",
              "world/attacks/robot1/comm", "world/bounds", "plots/mode/robot1",
              "plots/solve_ms/robot0", "plots/plan_age/robot1"):
        assert e in ents, e
    assert "world/bounds" in s["static"]
    assert s["scalars"]["plots/trace"] == [(k, 1.0 + 0.5 * k) for k in range(steps)]
    assert s["scalars"]["plots/mode/robot1"][5] == (5, viz.MODE_CODES["jammed"])
    rows = s["text"]
    assert {r["process"] for r in rows} == {"world", "robot0", "robot1"}
    assert {"process": "robot0", "step": 5, "level": "WARN",
            "text": "robot0 sensing_attack sensing0"} in rows
    assert any(r["process"] == "world" and r["text"] == "robot1 fault cut" for r in rows)


def test_dead_viewer_never_blocks_and_the_file_keeps_everything(tmp_path):
    port = closed_port()
    env = viz.launch_env(tmp_path, "live", connect=f"rerun+http://127.0.0.1:{port}/proxy")
    assert env["RTT_RERUN"] == "live"
    rec = Recorder.from_env("robot3", env=dict(env, RTT_RERUN_STRICT="1"))
    t0 = time.perf_counter()
    for k in range(300):
        rec.robot_step(k, 0.2 * k, 3, (0.01 * k, 0.0), "nominal", np.zeros((2, 2)),
                       np.repeat(np.eye(2)[None] * 0.1, 2, 0), solve_ms=float(k),
                       plan_age=0, is_coordinator=True)
    logging_s = time.perf_counter() - t0
    rec.close()
    assert not rec.live_connected
    assert logging_s < 10.0, logging_s  # generous: a blocking connect would take 5 s per try
    rrd = viz.finish(tmp_path)
    s = viz.read_summary(rrd)
    assert s["scalars"]["plots/solve_ms/robot3"] == [(k, float(k)) for k in range(300)]
    assert "world/robots/robot3" in s["entities"]


def test_live_viewer_receives_the_stream(tmp_path):
    """A real gRPC server on loopback gets the same data as the file."""
    port = closed_port()
    saved = tmp_path / "viewer.rrd"
    server = subprocess.Popen([sys.executable, "-m", "rerun", "--serve-grpc", "--bind",
                               "127.0.0.1", "--port", str(port), "--save", str(saved)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 20
        while server.poll() is None and time.monotonic() < deadline:
            try:  # a listening port sends no event to await
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.05)
        env = viz.launch_env(tmp_path, "live", connect=f"rerun+http://127.0.0.1:{port}/proxy")
        rec = Recorder.from_env("robot0", env=dict(env, RTT_RERUN_STRICT="1"))
        while not rec.live_connected and time.monotonic() < deadline:
            rec._live_thread.join(0.2)
        assert rec.live_connected
        for k in range(20):
            rec.robot_step(k, 0.2 * k, 0, (0.0, 0.0), "nominal", solve_ms=1.0)
        rec.close()
    finally:
        from rtt.view_cmd import stop
        stop(server)
    s = viz.read_summary(viz.finish(tmp_path))
    assert len(s["scalars"]["plots/solve_ms/robot0"]) == 20
    with pytest.warns(Warning):  # the server's --save file has no footer
        seen = viz.read_summary(saved)
    assert seen["scalars"]["plots/solve_ms/robot0"] == [(k, 1.0) for k in range(20)]


def test_view_without_display_says_so(tmp_path, monkeypatch, capsys):
    import argparse

    from rtt import view_cmd

    parser = argparse.ArgumentParser()
    view_cmd.register(parser.add_subparsers())
    (tmp_path / "run.rrd").write_bytes(b"")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert view_cmd.run(parser.parse_args(["view", str(tmp_path)])) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "--web" in err
    assert view_cmd.run(parser.parse_args(["view", str(tmp_path / "nope")])) == 2
    assert "no recording" in capsys.readouterr().err


def test_view_web_serves_on_loopback(tmp_path):
    from rtt.view_cmd import serve_web

    rec = Recorder("world", "file", spool_dir=tmp_path / ".rerun-spool", primary=True)
    rec.static_scene(((-1.0, 1.0), (-1.0, 1.0)), {})
    rec.close()
    rrd = viz.finish(tmp_path)
    proc, url = serve_web(rrd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert url.startswith("http://127.0.0.1:") and "proxy" in url
        import urllib.request

        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
    finally:
        from rtt.view_cmd import stop
        stop(proc)


def test_the_recording_and_the_report_draw_every_zone_alike(tmp_path):
    """The Rerun map drew zones at 1σ and 2σ, about twice the region report.png draws (where
    the attack field reaches recover ε), so a user holding one beside the other could not
    tell which was right. Both now draw that region: same centres, same semi-axes."""
    from rtt.report import zone_shapes
    from tracking.scenario import load_scenario

    sc = load_scenario("mixed")
    rec = Recorder("world", "file", spool_dir=tmp_path / ".rerun-spool",
                   zones=viz.zone_table(sc), primary=True)
    rec.static_scene(sc.bounds)
    rec.close()
    strips = viz.read_summary(viz.finish(tmp_path))["strips"]
    shapes = zone_shapes(sc)
    assert len(shapes) == len(sc.sensing_zones) + len(sc.comm_zones) == 5
    for z in shapes:
        (ring,) = strips[f"world/zones_truth/{z.key}/outline"]
        ring = np.array(ring, float)
        centre = (ring.max(axis=0) + ring.min(axis=0)) / 2
        assert centre == pytest.approx(z.center, abs=1e-4)
        half = (ring.max(axis=0) - ring.min(axis=0)) / 2
        assert half == pytest.approx(z.semi_axes, rel=1e-4), z.key


def test_the_map_shows_y_up_as_report_png_does(tmp_path):
    """Rerun's 2D view draws y down, so the live map was report.png mirrored: robot 1 and
    target 1 at the top of one and the bottom of the other. Whatever the recording shows
    above or right of something, report.png must show above or right of it too."""
    from rtt.report import report_figure
    from tracking.scenario import load_scenario
    from viz.blueprint import default_blueprint

    sc = load_scenario("mixed")
    targets = [[-2.5, -0.7], [-2.5, 0.7], [1.0, 2.0]]
    robots = {0: [-3.0, -1.5], 1: [-3.0, 1.5], 2: [2.5, 0.0]}
    m = {"scenario": "mixed", "method": "resilient", "seed": 0, "dt": 0.2, "steps": 2,
         "steps_completed": 2, "trace": [0.2, 0.1], "mse": [0.1, 0.1], "targets": [targets] * 2,
         "per_robot": {str(i): {"position": [p, p]} for i, p in robots.items()}, "events": []}
    ax = report_figure(m, sc).axes[0]
    ax.figure.canvas.draw()

    rec = Recorder("world", "file", spool_dir=tmp_path / ".rerun-spool",
                   zones=viz.zone_table(sc), primary=True)
    rec.static_scene(sc.bounds)
    rec.world_step(0, 0.0, targets, positions=robots)
    for i, p in robots.items():
        rec.robot_step(0, 0.0, i, p, "nominal")
    rec.close()
    s = viz.read_summary(viz.finish(tmp_path))

    (view,) = [v for v in _views(default_blueprint((sc.bounds.x, sc.bounds.y)).root_container)
               if type(v).__name__ == "Spatial2DView"]
    # A view's origin is its frame: a transform on the origin itself would not apply.
    assert str(view.origin).strip("/") == "" and "world" in s["transforms"]
    scale = np.array(s["transforms"]["world"][:2], float)

    def on_screen_rerun(p):  # the 2D view: x right, y down, in the origin's frame
        x, y = scale * np.asarray(p, float)
        return np.array([x, -y])

    def on_screen_report(p):  # matplotlib display coordinates: x right, y up
        return ax.transData.transform(p)

    drawn = {f"t{j}": s["points"][f"world/targets/target{j}"][0] for j in range(len(targets))}
    assert np.array([drawn[f"t{j}"] for j in range(len(targets))]) == pytest.approx(
        np.array(targets))
    drawn.update({z: np.mean(ring, axis=0) for z, (ring,) in
                  ((p.split("/")[2], r) for p, r in s["strips"].items()
                   if p.startswith("world/zones_truth/"))})
    drawn.update({f"r{i}": s["points"][f"world/robots/robot{i}"][0] for i in robots})
    assert np.array([drawn[f"r{i}"] for i in robots]) == pytest.approx(
        np.array(list(robots.values())))
    names = sorted(drawn)
    assert len(names) == len(targets) + len(robots) + 5
    for a in names:
        for b in names:
            apart = np.abs(np.subtract(drawn[a], drawn[b])) > 1e-6  # per axis
            d_rr = on_screen_rerun(drawn[a]) - on_screen_rerun(drawn[b])
            d_png = on_screen_report(drawn[a]) - on_screen_report(drawn[b])
            assert (np.sign(d_rr) == np.sign(d_png))[apart].all(), (a, b)


def _views(container):
    for c in getattr(container, "contents", None) or []:
        if hasattr(c, "origin"):
            yield c
        yield from _views(c)
