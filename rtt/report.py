"""`report.png` of one run: the map beside its trace and MSE curves.

Every `rtt run` draws it, so it must stay cheap: a bare Agg figure, no pyplot, one pass
over the metrics.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtt.figures import new_figure
from viz import zone_label, zone_table
from viz.palette import COMM_RGB, SENSING_RGB, TARGET_RGB, hex_of, robot_rgb

SENSING_COLOR = hex_of(SENSING_RGB)  # the zone and its attack markers, as in Rerun
COMM_COLOR = hex_of(COMM_RGB)
ZONE_CAPTION = ("zones drawn where the attack field φ ≥ recover ε (attacks recur, no "
                "recovery; the region time_in_zones counts); dashed: hidden, filled: revealed")


@dataclass(frozen=True)
class ZoneShape:
    label: str  # "S0", "C1" — sensing0 / comm1 in events
    key: str  # the events' zone name
    center: tuple[float, float]
    semi_axes: tuple[float, float]  # 0 when the field never reaches ε
    color: str


def zone_shapes(scenario) -> list[ZoneShape]:
    """Every zone as the Rerun recording draws it too (`viz.zone_table`), labelled."""
    out = []
    for key, look in zone_table(scenario).items():
        sensing = key.startswith("sensing")
        out.append(ZoneShape(zone_label(key), key, look.mean, look.semi_axes,
                             SENSING_COLOR if sensing else COMM_COLOR))
    return out


def first_known(events: list[dict]) -> dict[str, int]:
    """Zone name → step of its first zone_known event."""
    seen: dict[str, int] = {}
    for e in events:
        if e["kind"] == "zone_known" and e.get("zone") and e["zone"] not in seen:
            seen[e["zone"]] = e["step"]
    return seen


def _load_scenario(m: dict):
    from tracking.scenario import ScenarioError, load_scenario

    for ref in (m.get("scenario_source"), m.get("scenario")):
        if not ref:
            continue
        try:
            return load_scenario(ref)
        except (ScenarioError, OSError):
            continue
    return None


def write_report(run_dir: str | Path) -> Path:
    run_dir = Path(run_dir)
    m = json.loads((run_dir / "metrics.json").read_text())
    fig = report_figure(m, _load_scenario(m))
    path = run_dir / "report.png"
    fig.savefig(path)  # not palettised like the bench figures: that costs ~0.15 s a run
    return path


# Figure layout: the map, a legend column beside it (a legend on the map hid the starts of
# a 16-robot team), the two time plots.
FIG_SIZE = (15.0, 6.6)
LEGEND_ROWS = 16  # robot entries per legend column
LEGEND_COL_IN = 2.3  # inches a legend column takes
FAULT_COLOR = "#000000"


def report_figure(m: dict, scenario):
    """The figure of metrics `m`; axes[0] is the map, axes[1] the legend column, axes[2]
    and axes[3] the trace and MSE. `scenario` None: no bounds or zones."""
    cols = legend_columns(len(m["per_robot"]))
    # each legend column past the first widens the figure by its own width
    fig = new_figure(FIG_SIZE[0] + LEGEND_COL_IN * (cols - 1), FIG_SIZE[1])
    grid = fig.add_gridspec(2, 3, width_ratios=(1.0, 0.36 * cols, 0.95))
    ax_map = fig.add_subplot(grid[:, 0])
    ax_leg = fig.add_subplot(grid[:, 1])
    ax_tr = fig.add_subplot(grid[0, 2])
    ax_mse = fig.add_subplot(grid[1, 2], sharex=ax_tr)
    marks = run_marks(m)
    handles = _draw_map(ax_map, m, scenario, marks)
    dt = float(m["dt"])
    _draw_series(ax_tr, m["trace"], dt, "trace Σ tr(P) [m², log]", marks)
    _draw_series(ax_mse, m["mse"], dt, "MSE [m², log]", marks)
    ax_mse.set_xlabel("time [s]")
    ax_tr.tick_params(labelbottom=False)
    _draw_legend(ax_leg, handles, len(m["per_robot"]))
    fig.suptitle(f"{m['scenario']} · {m['method']} · seed {m['seed']} · "
                 f"{m['steps_completed']}/{m['steps']} steps · {len(m['per_robot'])} robots",
                 fontsize=13)
    fig.text(0.01, 0.008, ZONE_CAPTION + ".\nTime plots on a log axis; ticks at the foot: "
             "attacks; ▼ at the top: a new coordinator; ◆: a merge; dashed line: an injected "
             "fault.", fontsize=8.5, color="#444444", va="bottom")
    fig.subplots_adjust(left=0.05, right=0.985, top=0.92, bottom=0.12, wspace=0.12,
                        hspace=0.1)
    return fig


@dataclass(frozen=True)
class Mark:
    step: int
    robot: int
    kind: str  # "fault", "leader", "merge", "sensing_attack", "comm_attack"
    text: str = ""  # a fault's label on the time plots


def run_marks(m: dict) -> list[Mark]:
    """The events a reader looks for, in step order: attacks, injected faults, a robot that
    starts coordinating (not the first coordinator at step 0), and merges."""
    out = []
    for e in m["events"]:
        kind, step, robot = e["kind"], int(e["step"]), int(e["robot"])
        if kind in ("sensing_attack", "comm_attack"):
            out.append(Mark(step, robot, kind))
        elif kind == "fault":
            out.append(Mark(step, robot, kind, f"{e.get('fault', 'fault')} r{robot}"))
        elif kind == "leader" and step > 0:
            out.append(Mark(step, robot, kind))
        elif kind == "merge":
            out.append(Mark(step, robot, kind))
    return out


def _robot_color(n: int) -> str:
    return hex_of(robot_rgb(n))


def _draw_map(ax, m: dict, scenario, marks: list[Mark]) -> list:
    """Draw the map; the legend handles, in order."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Ellipse, Patch, Rectangle

    handles = []
    if scenario is not None:
        (x0, x1), (y0, y1) = scenario.bounds.x, scenario.bounds.y
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="#888888",
                               linewidth=1.0))
        pad = 0.03 * max(x1 - x0, y1 - y0)
        ax.set_xlim(x0 - pad, x1 + pad)
        ax.set_ylim(y0 - pad, y1 + pad)
        known = first_known(m["events"])
        dt = float(m["dt"])
        placed: list[tuple[float, float, float, float]] = []
        for z in zone_shapes(scenario):
            step = known.get(z.key)
            w, h = (2 * z.semi_axes[0], 2 * z.semi_axes[1])
            if w > 0:
                style = (dict(fill=True, facecolor=z.color, alpha=0.22, linestyle="-")
                         if step is not None else dict(fill=False, linestyle="--"))
                ax.add_patch(Ellipse(z.center, w, h, edgecolor=z.color, linewidth=1.3,
                                     gid=z.key, **style))
            ax.plot(*z.center, marker="x", color=z.color, markersize=5, linewidth=0)
            text = z.label if step is None else f"{z.label} seen step {step} ({step * dt:.0f} s)"
            x, y = _free_spot(ax, placed, z.center[0], z.center[1] + h / 2 + 0.05, text)
            ax.text(x, y, text, fontsize=8, color=z.color, ha="center", va="bottom",
                    gid=f"label:{z.key}",
                    bbox=dict(boxstyle="round,pad=0.15", facecolor="white", alpha=0.7,
                              edgecolor="none"))
        handles += [Patch(facecolor="none", edgecolor="#555555", linestyle="--",
                          label="zone, hidden"),
                    Patch(facecolor="#bbbbbb", edgecolor="#555555", label="zone, revealed")]
    targets = np.array(m["targets"], float)  # steps × targets × 2
    for j in range(targets.shape[1] if targets.ndim == 3 else 0):
        ax.plot(targets[:, j, 0], targets[:, j, 1], color=hex_of(TARGET_RGB), linewidth=1.2)
        ax.plot(*targets[0, j], marker="o", color=hex_of(TARGET_RGB), markersize=3.5)
        ax.plot(*targets[-1, j], marker=">", color=hex_of(TARGET_RGB), markersize=4.5)
    if targets.ndim == 3 and targets.shape[1]:
        handles.append(Line2D([], [], color=hex_of(TARGET_RGB), linewidth=1.2,
                              label="target (o start, > end)"))
    robots = sorted(m["per_robot"].items(), key=lambda kv: int(kv[0]))
    many = len(robots) > 8
    for rid, r in robots:
        pos = np.array(r["position"], float)
        if pos.size == 0:
            continue
        c = _robot_color(int(rid))
        ax.plot(pos[:, 0], pos[:, 1], color=c, linewidth=0.9 if many else 1.2,
                gid=f"robot{rid}")
        ax.plot(*pos[0], marker="o", color=c, markersize=4)
        ax.plot(*pos[-1], marker="s", color=c, markersize=4)
        handles.append(Line2D([], [], color=c, linewidth=2.0, label=f"robot {rid}"))
    handles.append(Line2D([], [], color="#666666", marker="o", linestyle="none",
                          markersize=4, label="robot: o start, ■ end"))
    handles += _draw_map_marks(ax, m, marks)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m] →")
    ax.set_ylabel("y [m] ↑")
    return handles


def _free_spot(ax, placed: list, x: float, y: float, text: str) -> tuple[float, float]:
    """A label position near (x, y) whose box overlaps none already placed (data units,
    from the font size and the axes' size), moved up a line at a time."""
    fig = ax.figure
    w_in, h_in = (ax.get_position().width * fig.get_figwidth(),
                  ax.get_position().height * fig.get_figheight())
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    line = 8 / 72 * 1.5 * (y1 - y0) / max(h_in, 1e-6)
    half_w = 0.5 * len(text) * 8 / 72 * 0.6 * (x1 - x0) / max(w_in, 1e-6)
    for _ in range(8):
        if not any(abs(x - px) < half_w + pw and abs(y - py) < line for px, py, pw, _ in placed):
            break
        y += line
    placed.append((x, y, half_w, line))
    return x, y


def _positions_at(m: dict, robot: int, step: int):
    pos = m["per_robot"].get(str(robot), {}).get("position", [])
    return pos[step] if 0 <= step < len(pos) else None


def _draw_map_marks(ax, m: dict, marks: list[Mark]) -> list:
    """Attacks (+), injected faults (X), new coordinators (★) and merges (◆), each where the
    robot was at that step; the legend handles of those drawn."""
    from matplotlib.lines import Line2D

    styles = {
        "sensing_attack": dict(marker="+", color=SENSING_COLOR, markersize=8,
                               markeredgewidth=1.6, label="sensing attack"),
        "comm_attack": dict(marker="+", color=COMM_COLOR, markersize=8, markeredgewidth=1.6,
                            label="comm attack"),
        "fault": dict(marker="X", color=FAULT_COLOR, markersize=10, markeredgecolor="white",
                      label="injected fault"),
        "leader": dict(marker="*", color="#ffd700", markersize=12, markeredgecolor="black",
                       label="new coordinator"),
        "merge": dict(marker="D", color="white", markersize=5.5, markeredgecolor="black",
                      label="merge (CI)"),
    }
    handles = []
    for kind, style in styles.items():
        pts = [p for mk in marks if mk.kind == kind
               if (p := _positions_at(m, mk.robot, mk.step)) is not None]
        if not pts:
            continue
        p = np.array(pts, float)
        label = f"{style['label']} ({len(p)})"
        kw = {k: v for k, v in style.items() if k != "label"}
        ax.plot(p[:, 0], p[:, 1], linestyle="none", gid=kind, zorder=5, **kw)
        handles.append(Line2D([], [], linestyle="none", label=label, **kw))
    return handles


def legend_columns(robots: int) -> int:
    return max(1, math.ceil(robots / LEGEND_ROWS))


def _draw_legend(ax, handles: list, robots: int) -> None:
    ax.axis("off")
    cols = legend_columns(robots)
    ax.legend(handles=handles, loc="upper left", ncol=cols, frameon=False, fontsize=8,
              handlelength=1.6, columnspacing=0.8, borderaxespad=0.0)


def _draw_series(ax, values: list, dt: float, ylabel: str, marks: list[Mark]) -> None:
    """One curve on a log axis (always: a scale that changed from run to run could not be
    compared), the attacks as ticks at its foot, new coordinators and merges at its top
    and injected faults as dashed lines."""
    y = np.array([np.nan if v is None else v for v in values], float)
    t = np.arange(len(y)) * dt
    y_plot = np.where(y > 0, y, np.nan)
    ax.plot(t, y_plot, color="#333333", linewidth=1.3)
    ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.25)
    if len(t):
        ax.set_xlim(t[0], t[-1])
    axis = ax.get_xaxis_transform()
    for kind, color in (("sensing_attack", SENSING_COLOR), ("comm_attack", COMM_COLOR)):
        ts = [mk.step * dt for mk in marks if mk.kind == kind]
        if ts:  # one collection, not a line per attack: this figure is drawn on every run
            ax.vlines(ts, 0, 0.05, transform=axis, color=color, linewidth=1.0)
    leads = [mk for mk in marks if mk.kind == "leader"]
    if leads:
        ax.scatter([mk.step * dt for mk in leads], [0.96] * len(leads), transform=axis,
                   marker="v", s=28, c=[_robot_color(mk.robot) for mk in leads],
                   edgecolors="black", linewidths=0.5, zorder=5, clip_on=False, gid="leader")
    merges = [mk.step * dt for mk in marks if mk.kind == "merge"]
    if merges:
        ax.scatter(merges, [0.90] * len(merges), transform=axis, marker="D", s=14,
                   c="white", edgecolors="black", linewidths=0.6, zorder=5, gid="merge")
    for mk in (mk for mk in marks if mk.kind == "fault"):
        ax.axvline(mk.step * dt, color=FAULT_COLOR, linestyle="--", linewidth=1.0, gid="fault")
        ax.text(mk.step * dt, 0.80, f" {mk.text}", transform=axis, fontsize=7.5,
                color=FAULT_COLOR, va="top")
