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

from rtt.figures import LOG_SPREAD, new_figure

SENSING_COLOR = "#d62728"  # red, as the sensing-attack markers
COMM_COLOR = "#1f77b4"  # blue, as the comm-attack markers
ROBOT_COLORS = ("#9467bd", "#2ca02c", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
ZONE_CAPTION = ("zones drawn where the attack field φ ≥ recover ε (attacks recur, no "
                "recovery; the region time_in_zones counts); dashed: hidden, filled: revealed")


@dataclass(frozen=True)
class ZoneShape:
    label: str  # "S0", "C1" — sensing0 / comm1 in events
    key: str  # the events' zone name
    center: tuple[float, float]
    semi_axes: tuple[float, float]  # 0 when the field never reaches ε
    color: str


def danger_region(mean, cov, eps: float) -> tuple[float, float]:
    """Semi-axes of {x: φ(x) ≥ eps} for the Gaussian pdf φ with diagonal cov."""
    # φ = exp(-q/2) / (2π sqrt|Σ|) ≥ eps  ⇔  q ≤ -2 ln(2π sqrt|Σ| eps)
    level = -2.0 * math.log(2.0 * math.pi * math.sqrt(cov[0] * cov[1]) * eps)
    if level <= 0:
        return (0.0, 0.0)
    return (math.sqrt(cov[0] * level), math.sqrt(cov[1] * level))


def zone_shapes(scenario) -> list[ZoneShape]:
    eps = scenario.attack.recover_eps
    out = [ZoneShape(f"S{i}", f"sensing{i}", tuple(z.mean), danger_region(z.mean, z.cov, eps),
                     SENSING_COLOR) for i, z in enumerate(scenario.sensing_zones)]
    out += [ZoneShape(f"C{i}", f"comm{i}", tuple(z.mean), danger_region(z.mean, z.cov, eps),
                      COMM_COLOR) for i, z in enumerate(scenario.comm_zones)]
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


def report_figure(m: dict, scenario):
    """The figure of metrics `m`; axes[0] is the map. `scenario` None: no bounds or zones."""
    fig = new_figure(12, 5.6)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.05, 1.0))
    ax_map = fig.add_subplot(grid[:, 0])
    ax_tr = fig.add_subplot(grid[0, 1])
    ax_mse = fig.add_subplot(grid[1, 1], sharex=ax_tr)
    _draw_map(ax_map, m, scenario)
    dt = float(m["dt"])
    attacks = [(e["step"] * dt, e["kind"]) for e in m["events"]
               if e["kind"] in ("sensing_attack", "comm_attack")]
    _draw_series(ax_tr, m["trace"], dt, "trace Σ tr(P) [m²]", attacks)
    _draw_series(ax_mse, m["mse"], dt, "MSE [m²]", attacks)
    ax_mse.set_xlabel("time [s]")
    ax_tr.tick_params(labelbottom=False)
    fig.suptitle(f"{m['scenario']} · {m['method']} · seed {m['seed']} · "
                 f"{m['steps_completed']}/{m['steps']} steps", fontsize=12)
    fig.text(0.01, 0.01, ZONE_CAPTION + "; ticks under the curves: attacks", fontsize=7.5,
             color="#444444")
    fig.subplots_adjust(left=0.06, right=0.98, top=0.91, bottom=0.1, wspace=0.22, hspace=0.12)
    return fig


def _draw_map(ax, m: dict, scenario) -> None:
    from matplotlib.patches import Ellipse, Rectangle

    if scenario is not None:
        (x0, x1), (y0, y1) = scenario.bounds.x, scenario.bounds.y
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="#888888",
                               linewidth=1.0))
        pad = 0.03 * max(x1 - x0, y1 - y0)
        ax.set_xlim(x0 - pad, x1 + pad)
        ax.set_ylim(y0 - pad, y1 + pad)
        known = first_known(m["events"])
        dt = float(m["dt"])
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
            ax.text(z.center[0], z.center[1] + h / 2 + 0.05, text, fontsize=8, color=z.color,
                    ha="center", va="bottom")
    targets = np.array(m["targets"], float)  # steps × targets × 2
    for j in range(targets.shape[1] if targets.ndim == 3 else 0):
        ax.plot(targets[:, j, 0], targets[:, j, 1], color="black", linewidth=1.4,
                label="target truth" if j == 0 else None)
        ax.plot(*targets[0, j], marker="o", color="black", markersize=4)
        ax.plot(*targets[-1, j], marker=">", color="black", markersize=5)
    for n, (rid, r) in enumerate(sorted(m["per_robot"].items(), key=lambda kv: int(kv[0]))):
        pos = np.array(r["position"], float)
        if pos.size == 0:
            continue
        c = ROBOT_COLORS[n % len(ROBOT_COLORS)]
        ax.plot(pos[:, 0], pos[:, 1], color=c, linewidth=1.2, label=f"robot {rid}")
        ax.plot(*pos[0], marker="o", color=c, markersize=4)
        ax.plot(*pos[-1], marker="s", color=c, markersize=4)
    _draw_attacks(ax, m)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="lower left", fontsize=7.5, framealpha=0.8)


def _draw_attacks(ax, m: dict) -> None:
    pts: dict[str, list] = {"sensing_attack": [], "comm_attack": []}
    for e in m["events"]:
        if e["kind"] in pts:
            pos = m["per_robot"].get(str(e["robot"]), {}).get("position", [])
            if e["step"] < len(pos):
                pts[e["kind"]].append(pos[e["step"]])
    for kind, color, label in (("sensing_attack", SENSING_COLOR, "sensing attack"),
                               ("comm_attack", COMM_COLOR, "comm attack")):
        if pts[kind]:
            p = np.array(pts[kind], float)
            ax.plot(p[:, 0], p[:, 1], linestyle="none", marker="+", color=color,
                    markersize=8, markeredgewidth=1.6, label=f"{label} ({len(p)})", gid=kind)


def _draw_series(ax, values: list, dt: float, ylabel: str, attacks) -> None:
    y = np.array([np.nan if v is None else v for v in values], float)
    t = np.arange(len(y)) * dt
    ax.plot(t, y, color="#333333", linewidth=1.3)
    pos = y[np.isfinite(y) & (y > 0)]
    if pos.size and pos.max() / pos.min() > LOG_SPREAD:
        ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if len(t):
        ax.set_xlim(t[0], t[-1])
    for kind, color in (("sensing_attack", SENSING_COLOR), ("comm_attack", COMM_COLOR)):
        ts = [t_ for t_, k in attacks if k == kind]
        if ts:  # one collection, not a line per attack: this figure is drawn on every run
            ax.vlines(ts, 0, 0.05, transform=ax.get_xaxis_transform(), color=color,
                      linewidth=1.0)
