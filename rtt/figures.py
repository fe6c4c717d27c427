"""The paper's figure pair per scenario: trace and MSE over time, mean ± 1 std over seeds.

Drawn on a bare Agg `Figure` (no pyplot): no global state, safe in worker processes, and
the import stays cheap for `rtt run`'s report.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rtt.bench import Cell

# Resilient blue and vanilla red as in the paper.
METHOD_COLORS = {"resilient": "#1f77b4", "vanilla": "#d62728", "individual": "#ff7f0e",
                 "oracle": "#2ca02c"}
METHOD_ORDER = ("resilient", "individual", "vanilla", "oracle")
# Line style, width and draw order per method: the lower a line is drawn, the wider it is,
# and the top two are dashed and dotted, so where curves coincide (oracle on resilient, in
# every figure before) each still shows.
METHOD_LINES = {"vanilla": ("-", 3.4, 2), "resilient": ("-", 2.2, 3),
                "individual": ("--", 1.4, 4), "oracle": (":", 1.6, 5)}
# Mean curves spanning more than this factor get a log axis, or the low ones flatten to 0.
LOG_SPREAD = 20.0


def new_figure(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, path: Path) -> Path:
    """PNG with a 256-colour palette: these figures are committed, and full RGB with
    anti-aliased noisy curves runs to ~3x the bytes for no visible difference."""
    from PIL import Image

    fig.canvas.draw()
    img = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())).convert("RGB")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    img.quantize(256, method=Image.Quantize.MEDIANCUT).save(tmp, format="PNG", optimize=True)
    tmp.replace(path)
    return path


def ordered(methods) -> list[str]:
    return sorted(methods, key=lambda m: (METHOD_ORDER.index(m) if m in METHOD_ORDER else 99, m))


def series_panel(ax, t: np.ndarray, curves: dict[str, tuple[np.ndarray, np.ndarray]],
                 ylabel: str) -> None:
    """Mean lines with ±1 std bands; `curves` maps method → (mean, std)."""
    means = [m[np.isfinite(m) & (m > 0)] for m, _ in curves.values()]
    pos = np.concatenate(means) if means else np.array([])
    log = pos.size > 0 and pos.max() / pos.min() > LOG_SPREAD
    floor = pos.min() * 0.5 if log else None
    for method in ordered(curves):
        mean, std = curves[method]
        color = METHOD_COLORS.get(method, None)
        lo = mean - std
        if log:
            # A band below zero has no place on a log axis: it runs to the floor instead.
            lo = np.maximum(lo, floor)
        ax.fill_between(t, lo, mean + std, color=color, alpha=0.18, linewidth=0)
        style, width, z = METHOD_LINES.get(method, ("-", 1.6, 2))
        ax.plot(t, mean, color=color, linestyle=style, linewidth=width, zorder=z, label=method)
    if log:
        ax.set_yscale("log")
        ax.set_ylim(bottom=floor)
    else:
        ax.set_ylim(bottom=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel + (" (log)" if log else ""))
    ax.set_xlim(t[0], t[-1])
    ax.grid(True, alpha=0.3)


def mean_std(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = np.nanmean(rows, axis=0)
    std = np.nanstd(rows, axis=0, ddof=1) if rows.shape[0] > 1 else np.zeros_like(mean)
    return mean, std


def trace_mse_figure(scenario: str, cells: dict[str, "Cell"], path: Path) -> Path:
    """`path`: the pair side by side, one colour per method, over every seed in `cells`."""
    fig = new_figure(11, 4.0)
    ax_tr, ax_mse = fig.subplots(1, 2)
    any_cell = next(iter(cells.values()))
    t = np.arange(any_cell.trace.shape[1]) * any_cell.dt
    series_panel(ax_tr, t, {m: mean_std(c.trace) for m, c in cells.items()},
                 "trace of estimate covariance [m²]")
    series_panel(ax_mse, t, {m: mean_std(c.mse) for m, c in cells.items()},
                 "MSE of target estimates [m²]")
    n = max(len(c.seeds) for c in cells.values())
    ax_tr.set_title(r"trace $\Sigma_j\,\mathrm{tr}(P_j)$")
    ax_mse.set_title("mean squared position error")
    ax_tr.legend(loc="upper left", fontsize=9)
    fig.suptitle(f"{scenario}: mean ± 1 std over {n} seeds", fontsize=12)
    fig.tight_layout()
    return save_png(fig, path)
