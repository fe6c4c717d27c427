"""What a chaos campaign wrote, summed up: summary.json, summary.md, a trace figure per
scenario (each run against its fault-free run, fault windows shaded, recoveries marked)
and the recovery- and failover-time distributions."""

from __future__ import annotations

import json
import textwrap
from collections import defaultdict
from pathlib import Path

import numpy as np

from rtt.chaos import ChaosRun, Verdict, windows
from rtt.figures import new_figure, save_png

PANEL_COLS = 4


def _stats(xs: list[float]) -> dict:
    if not xs:
        return {"n": 0, "median": None, "max": None}
    return {"n": len(xs), "median": round(float(np.median(xs)), 3),
            "max": round(float(np.max(xs)), 3)}


def summary(verdicts: list[Verdict]) -> dict:
    by_kind: dict[str, list[float]] = defaultdict(list)
    by_signal: dict[str, list[float]] = defaultdict(list)
    for v in verdicts:
        for r in v.recoveries:
            by_kind[f"{r['kind']} ({clock_name(v)})"].append(r["s"])
        for f in v.failovers:
            by_signal[f"{f['signal']} ({clock_name(v)})"].append(f["s"])
    kinds = sorted({parse_kind(f) for v in verdicts for f in v.run["faults"]})
    return {
        "runs": len(verdicts),
        "lockstep": sum(v.run["clock"] == "sim" for v in verdicts),
        "wall": sum(v.run["clock"] == "wall" for v in verdicts),
        "robots": sorted({v.run["robots"] for v in verdicts}),
        "fault_kinds": kinds,
        "violations": sum(len(v.violations) for v in verdicts),
        "runs_violating": [v.run["id"] for v in verdicts if v.violations],
        "recovery_s": {k: _stats(x) for k, x in sorted(by_kind.items())},
        "failover_s": {k: _stats(x) for k, x in sorted(by_signal.items())},
        "trace_ratio": _stats([v.trace_ratio for v in verdicts if v.trace_ratio is not None]),
        "lockstep_thaw_step_ms": _stats([x for v in verdicts for x in v.thaw_ms]),
    }


def clock_name(v: Verdict) -> str:
    return "wall" if v.run["clock"] == "wall" else "lockstep"


def _table(stats: dict) -> list[str]:
    return [f"| {k} | {x['n']} | {x['median']} | {x['max']} |" for k, x in stats.items()]


def parse_kind(spec: str) -> str:
    return spec.split(":", 1)[0]


def markdown(s: dict, verdicts: list[Verdict], command: str) -> str:
    lines = ["# Chaos campaign", "", f"`{command}`", "",
             f"{s['runs']} runs ({s['lockstep']} lockstep, {s['wall']} wall clock), teams of "
             f"{', '.join(map(str, s['robots']))} robots, fault kinds: "
             f"{', '.join(s['fault_kinds'])}. **{s['violations']} violations**"
             + (f" in {', '.join(s['runs_violating'])}." if s["runs_violating"] else "."), "",
             "## From the end of a fault to one group per connected set (s)", "",
             "| fault (clock) | n | median | max |", "|---|---|---|---|"]
    lines += _table(s["recovery_s"])
    lines += ["", "## Failover: coordinator killed (SIGKILL) or frozen (SIGSTOP) to a new one (s)",
              "", "| signal (clock) | n | median | max |", "|---|---|---|---|"]
    lines += _table(s["failover_s"])
    tr = s["trace_ratio"]
    th = s["lockstep_thaw_step_ms"]
    lines += ["", f"Trace 5 s after the last fault over the fault-free run's: median "
              f"{tr['median']}, max {tr['max']} ({tr['n']} runs).", ""]
    if th["n"]:
        lines += [f"Lockstep: wall time of the step at which a frozen robot is thawed (the "
                  f"world waits until it is back on the bus): median {th['median']} ms, max "
                  f"{th['max']} ms ({th['n']} thaws).", ""]
    bad = [v for v in verdicts if v.violations]
    if bad:
        lines += ["## Violations", ""]
        for v in bad:
            for x in v.violations:
                at = f" at step {x['step']}" if "step" in x else ""
                lines.append(f"- {v.run['id']} `{x['invariant']}`{at}: {x['detail']}  \n"
                             f"  reproduce: `{v.command}`")
        lines.append("")
    return "\n".join(lines)


def trace_figures(out: Path, verdicts: list[Verdict], fault_free) -> list[Path]:
    """One figure per scenario: a panel per run, its trace against the fault-free run's
    (log scale), fault windows shaded, each recovery to one group a green line, each
    violation a red mark."""
    by_sc: dict[str, list[Verdict]] = defaultdict(list)
    for v in verdicts:
        by_sc[Path(v.run["scenario"]).stem].append(v)
    paths = []
    for name, vs in sorted(by_sc.items()):
        rows = (len(vs) + PANEL_COLS - 1) // PANEL_COLS
        fig = new_figure(4.2 * min(PANEL_COLS, len(vs)), 2.9 * rows)
        axes = np.atleast_1d(fig.subplots(rows, min(PANEL_COLS, len(vs)), squeeze=False).ravel())
        for ax, v in zip(axes, vs):
            _panel(ax, out, v, fault_free)
        for ax in axes[len(vs):]:
            ax.set_visible(False)
        axes[0].legend(loc="upper right", fontsize=7)
        fig.suptitle(textwrap.fill(f"{name}: trace under faults (blue), fault-free (grey); "
                                   "shaded: fault windows; green: one group again; red ×: "
                                   "violation", 45 * min(PANEL_COLS, len(vs))), fontsize=10)
        fig.tight_layout()
        paths.append(save_png(fig, out / f"{name}_chaos.png"))
    return paths


def _panel(ax, out: Path, v: Verdict, fault_free) -> None:
    try:
        m = json.loads((out / "runs" / v.run["id"] / "metrics.json").read_text())
    except (OSError, ValueError):
        ax.set_title(f"{v.run['id']}: no metrics", fontsize=8)
        return
    base = fault_free(ChaosRun.of(v.run), m)
    dt = m["dt"]
    tr = np.array([np.nan if x is None else x for x in m["trace"]], float)
    ref = np.array(base["trace"][:len(tr)], float)
    t = np.arange(len(tr)) * dt
    killed = any(f["spec"].startswith("kill") for f in m.get("faults_fired", []))
    ax.plot(t[:len(ref)], ref, color="0.55", linewidth=1.2,
            label="fault-free" + (" (survivors)" if killed else ""))
    ax.plot(t, tr, color="#1f77b4", linewidth=1.2, label="faulted")
    ends = {}
    for w in windows(m):
        ax.axvspan(w.start * dt, max(w.end, w.start + 1) * dt, color="#d62728", alpha=0.15)
        ends[w.spec] = w.end * dt
    for r in v.recoveries:
        if r["spec"] in ends:
            ax.axvline(ends[r["spec"]] + r["s"], color="#2ca02c", linewidth=1.0)
    for x in v.violations:
        if "step" in x and x["step"] < len(tr):
            y = tr[x["step"]] if np.isfinite(tr[x["step"]]) else np.nanmax(tr)
            ax.plot([x["step"] * dt], [y], "x", color="#d62728", markersize=7)
    ax.set_yscale("log")
    ax.set_title(textwrap.fill(f"{v.run['id']} ({clock_name(v)}, seed {v.run['seed']}): "
                               + "; ".join(v.run["faults"]), 62),
                 fontsize=7)
    ax.set_xlabel("time [s]", fontsize=8)
    ax.set_ylabel("trace [m²]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, alpha=0.3)


def distribution_figure(out: Path, s: dict) -> Path:
    """Median and max recovery (per fault kind) and failover (per signal) times."""
    fig = new_figure(11, 3.8)
    ax_r, ax_f = fig.subplots(1, 2)
    for ax, key, title in ((ax_r, "recovery_s", "end of fault → one group per connected set"),
                           (ax_f, "failover_s", "coordinator lost → new coordinator")):
        items = [(k, x) for k, x in s[key].items() if x["n"]]
        y = np.arange(len(items))
        ax.barh(y, [x["max"] for _, x in items], color="#ff7f0e", alpha=0.5, label="max")
        ax.barh(y, [x["median"] for _, x in items], color="#1f77b4", label="median")
        ax.set_yticks(y, [f"{k} (n={x['n']})" for k, x in items], fontsize=8)
        top = max([x["max"] for _, x in items], default=0.0)
        # Lockstep recovers within the step (0 s): the axis still spans a few steps, and
        # each bar says its numbers, so an empty-looking bar reads as "at once".
        ax.set_xlim(0, max(0.5, 1.3 * top))
        for yi, (_, x) in zip(y, items):
            ax.text(x["max"] + 0.01, yi, f"{x['median']:g} / {x['max']:g} s", va="center",
                    fontsize=7)
        ax.set_xlabel("seconds of run time (median / max)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, axis="x", alpha=0.3)
    ax_r.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return save_png(fig, out / "recovery_times.png")
