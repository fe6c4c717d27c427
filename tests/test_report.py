"""report.png of a run and the bench's figure pair: what they draw, and that they stay cheap."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from rtt.figures import LOG_SPREAD, trace_mse_figure
from rtt.report import first_known, report_figure, write_report
from tracking.scenario import load_scenario
from tracking.zones import attack_field, danger_semi_axes as danger_region


@pytest.fixture(scope="module")
def sensing_run(tmp_path_factory):
    """sensing, seed 0: the zone attacks robot 1 at step 67 and is revealed then."""
    from rtt.memory_run import run_memory

    out = tmp_path_factory.mktemp("run")
    run_memory(load_scenario("sensing"), "resilient", 0, 120).write(out)
    return out


def test_write_report_draws_the_run_into_a_png(sensing_run):
    """Read back, not only its magic bytes: the figure's size, and the robots' colours in it
    (a blank or a failed drawing is still a valid PNG)."""
    # Its cost (≈ 0.3 s after matplotlib's import) is measured, not asserted: see the note.
    import matplotlib.image as mimage

    from rtt.report import FIG_SIZE
    from viz.palette import robot_rgb

    path = write_report(sensing_run)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mimage.imread(path)[..., :3]
    dpi = img.shape[1] / FIG_SIZE[0]
    assert img.shape[0] == pytest.approx(FIG_SIZE[1] * dpi, abs=1)
    assert (img < 0.95).any(axis=-1).mean() > 0.05  # far from blank
    area = img[:, :int(0.42 * img.shape[1])]  # the map, left of the legend column
    for i in (0, 1):  # each robot's trajectory is drawn on it in its colour (~260–320 px)
        rgb = np.asarray(robot_rgb(i), float) / 255
        near = np.abs(area - rgb).max(axis=-1) < 0.04
        assert near.sum() > 150, (i, near.sum())


def test_revealed_zone_is_filled_and_dated(sensing_run):
    m = json.loads((sensing_run / "metrics.json").read_text())
    step = first_known(m["events"])["sensing0"]
    ax = report_figure(m, load_scenario("sensing")).axes[0]
    zone = next(p for p in ax.patches if p.get_gid() == "sensing0")
    assert zone.get_fill() and zone.get_linestyle() == "-"
    assert any(f"seen step {step}" in t.get_text() for t in ax.texts)


def test_hidden_zones_dashed_and_attacks_at_the_robots_position():
    sc = load_scenario("mixed")
    steps = 4
    pos = {"0": [[-3.0, -1.0 + 0.1 * k] for k in range(steps)],
           "1": [[-3.0, 1.0 - 0.1 * k] for k in range(steps)]}
    m = {"scenario": "mixed", "method": "resilient", "seed": 0, "dt": 0.2, "steps": steps,
         "steps_completed": steps, "trace": [0.2, 0.1, 0.1, 0.1], "mse": [0.1] * steps,
         "targets": [[[-2.5, -0.7], [-2.5, 0.7]]] * steps,
         "per_robot": {r: {"position": p} for r, p in pos.items()},
         "events": [{"step": 2, "robot": 1, "kind": "comm_attack", "zone": "comm1"},
                    {"step": 2, "robot": 1, "kind": "zone_known", "zone": "comm1"},
                    {"step": 3, "robot": 0, "kind": "sensing_attack", "zone": "sensing1"},
                    {"step": 3, "robot": 0, "kind": "zone_known", "zone": "sensing1"},
                    {"step": 3, "robot": 1, "kind": "zone_known", "zone": "comm1"}]}
    ax = report_figure(m, sc).axes[0]
    zones = {p.get_gid(): p for p in ax.patches if p.get_gid()}
    assert set(zones) == {"sensing0", "sensing1", "sensing2", "comm0", "comm1"}
    for gid in ("sensing0", "sensing2", "comm0"):
        assert not zones[gid].get_fill() and zones[gid].get_linestyle() == "--"
    assert zones["comm1"].get_fill() and zones["sensing1"].get_fill()
    texts = [t.get_text() for t in ax.texts]
    assert "C1 seen step 2 (0 s)" in texts, texts  # the first reveal, not the later one
    marks = {ln.get_gid(): ln for ln in ax.lines if ln.get_gid()}
    assert marks["comm_attack"].get_xydata().tolist() == [pos["1"][2]]
    assert marks["sensing_attack"].get_xydata().tolist() == [pos["0"][3]]
    assert marks["comm_attack"].get_marker() == "+"


def synthetic_run(robots: int, steps: int = 6, events=()) -> dict:
    """A metrics dict of `robots` robots on the `mixed` map, each on its own row."""
    ys = np.linspace(-2.5, 2.5, robots)
    return {"scenario": "mixed", "method": "resilient", "seed": 0, "dt": 0.2, "steps": steps,
            "steps_completed": steps, "trace": [0.3 / (k + 1) for k in range(steps)],
            "mse": [0.05] * steps, "targets": [[[-2.5, -0.7], [-2.5, 0.7]]] * steps,
            "per_robot": {str(i): {"position": [[-3.5 + 0.2 * k, float(y)] for k in range(steps)]}
                          for i, y in enumerate(ys)},
            "events": list(events)}


@pytest.mark.parametrize("robots", [2, 6, 16, 32])
def test_the_legend_stays_off_the_map_and_every_robot_has_its_own_colour(robots):
    """At 16 robots the legend covered the starts, and colours repeated from the seventh."""
    fig = report_figure(synthetic_run(robots), load_scenario("mixed"))
    ax_map, ax_leg = fig.axes[0], fig.axes[1]
    assert ax_map.get_legend() is None
    labels = [t.get_text() for t in ax_leg.get_legend().get_texts()]
    assert [f"robot {i}" for i in range(robots)] == [x for x in labels if re.fullmatch(r"robot \d+", x)]
    colours = {ln.get_color() for ln in ax_map.lines if (ln.get_gid() or "").startswith("robot")}
    assert len(colours) == robots
    fig.canvas.draw()  # the legend's columns fit beside the map, not over it
    leg_box = ax_leg.get_legend().get_window_extent()
    assert leg_box.x0 >= ax_map.get_window_extent().x1 - 1
    assert leg_box.x1 <= fig.axes[2].get_window_extent().x0 + 1


def test_faults_coordinators_and_merges_are_marked_on_the_map_and_in_time():
    events = [{"step": 0, "robot": 0, "kind": "leader", "term": 256},
              {"step": 2, "robot": 0, "kind": "fault", "fault": "kill"},
              {"step": 3, "robot": 1, "kind": "leader", "term": 513},
              {"step": 4, "robot": 2, "kind": "merge", "leader": 1}]
    m = synthetic_run(3, events=events)
    fig = report_figure(m, load_scenario("mixed"))
    ax_map, ax_tr = fig.axes[0], fig.axes[2]
    marks = {ln.get_gid(): ln.get_xydata().tolist() for ln in ax_map.lines if ln.get_gid()}
    pos = lambda r, s: m["per_robot"][str(r)]["position"][s]  # noqa: E731
    assert marks["fault"] == [pos(0, 2)]
    assert marks["leader"] == [pos(1, 3)]  # the first coordinator at step 0 is no news
    assert marks["merge"] == [pos(2, 4)]
    faults = [ln for ln in ax_tr.lines if ln.get_gid() == "fault"]
    assert [ln.get_xdata()[0] for ln in faults] == [pytest.approx(0.4)]
    assert any("kill r0" in t.get_text() for t in ax_tr.texts)
    (leader,) = [c for c in ax_tr.collections if c.get_gid() == "leader"]
    assert leader.get_offsets()[:, 0].tolist() == [pytest.approx(0.6)]


@pytest.mark.parametrize("spread", [1.5, 1e4])
def test_the_time_plots_keep_one_stated_scale_whatever_the_spread(spread):
    """The trace axis switched between linear and log from run to run."""
    m = synthetic_run(2)
    m["trace"] = list(np.geomspace(1.0, 1.0 / spread, m["steps"]))
    fig = report_figure(m, load_scenario("mixed"))
    for ax in fig.axes[2:]:
        assert ax.get_yscale() == "log" and "log" in ax.get_ylabel()


def test_danger_region_is_where_the_field_reaches_recover_eps():
    mean, cov, eps = (0.5, -0.2), (0.3, 0.5), 0.15
    a, b = danger_region(mean, cov, eps)
    assert attack_field(np.array([mean[0] + a, mean[1]]), mean, cov) == pytest.approx(eps)
    assert attack_field(np.array([mean[0], mean[1] - b]), mean, cov) == pytest.approx(eps)
    peak = 1 / (2 * math.pi * math.sqrt(cov[0] * cov[1]))
    assert danger_region(mean, cov, peak * 1.01) == (0.0, 0.0)


class _Cell:
    def __init__(self, trace, mse):
        self.trace, self.mse, self.dt, self.seeds = trace, mse, 0.1, list(range(len(trace)))


def _cells(scale_vanilla: float) -> dict:
    rng = np.random.default_rng(0)
    base = 0.05 + 0.01 * rng.random((3, 50))
    return {"resilient": _Cell(base, base / 2), "vanilla": _Cell(base * scale_vanilla, base)}


@pytest.mark.parametrize("scale, log", [(1.5, False), (LOG_SPREAD * 10, True)])
def test_figure_pair_goes_log_only_for_a_wide_spread(tmp_path, scale, log):
    from rtt.figures import mean_std, new_figure, series_panel

    path = trace_mse_figure("demo", _cells(scale), tmp_path / "demo_trace_mse.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size <= 150_000
    ax = new_figure(4, 3).subplots()
    series_panel(ax, np.arange(50) * 0.1,
                 {m: mean_std(c.trace) for m, c in _cells(scale).items()}, "y")
    assert (ax.get_yscale() == "log") is log
    assert ax.get_xlabel() == "time [s]"
    colours = {ln.get_label(): ln.get_color() for ln in ax.lines}
    assert colours == {"resilient": "#1f77b4", "vanilla": "#d62728"}


def test_every_method_shows_where_the_curves_coincide(tmp_path):
    """In every bench figure the oracle curve hid the resilient one. With equal curves for
    all four methods, each method's colour is still on the rendered trace panel."""
    from PIL import Image

    from rtt.figures import METHOD_COLORS

    rng = np.random.default_rng(2)
    base = 0.05 + 0.01 * rng.random((3, 50))
    cells = {m: _Cell(base, base) for m in ("resilient", "individual", "vanilla", "oracle")}
    path = trace_mse_figure("demo", cells, tmp_path / "same.png")
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    panel = img[:, : img.shape[1] // 2]  # the trace panel: no legend patch counts there...
    panel = panel[int(0.2 * panel.shape[0]):]  # ...below the legend in its upper left
    for method, hexcol in METHOD_COLORS.items():
        rgb = np.array([int(hexcol[i:i + 2], 16) for i in (1, 3, 5)])
        near = (np.abs(panel - rgb).sum(axis=2) < 40).sum()
        assert near > 50, (method, near)
