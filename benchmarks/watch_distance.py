r"""What knowing zones early costs on a scenario: how far the targets are from the robots
watching them, beside the sensing attacks taken, per method, from a finished `rtt bench`.

    .venv/bin/python benchmarks/watch_distance.py runs/bench-h5 mixed \
        docs/figures/mixed_horizon5_distance.png

Left: each target's distance to its nearest robot, averaged over targets, mean ± 1 std over
seeds. Right: sensing attacks so far, mean over seeds. Prints each method's run mean of the
distance (mean ± std over seeds) and its total sensing attacks. docs/results.md ("Oracle
against resilient") cites it: oracle takes fewer attacks and watches from farther away.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from rtt.figures import METHOD_COLORS, METHOD_LINES, new_figure, ordered, save_png, series_panel


def watch_distance(m: dict) -> np.ndarray:
    """Per step: the mean over targets of each target's distance to its nearest robot."""
    robots = np.array([m["per_robot"][i]["position"] for i in sorted(m["per_robot"], key=int)])
    targets = np.array(m["targets"])  # (steps, targets, 2)
    robots = robots.transpose(1, 0, 2)  # (steps, robots, 2)
    d = np.linalg.norm(targets[:, :, None, :] - robots[:, None, :, :], axis=-1)
    return d.min(axis=2).mean(axis=1)


def attacks_so_far(m: dict) -> np.ndarray:
    hits = np.zeros(m["steps_completed"])
    for e in m["events"]:
        if e["kind"] == "sensing_attack" and e["step"] < hits.size:
            hits[e["step"]] += 1
    return np.cumsum(hits)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bench", type=Path, help="an `rtt bench --out` folder")
    ap.add_argument("scenario")
    ap.add_argument("png", type=Path)
    args = ap.parse_args(argv)
    root = args.bench / "runs" / args.scenario
    if not root.is_dir():
        print(f"watch_distance: no runs of {args.scenario!r} under {args.bench}", file=sys.stderr)
        return 2
    dist, hits, dt = {}, {}, None
    for method_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        runs = [json.loads(f.read_text()) for f in sorted(method_dir.glob("seed-*/metrics.json"))]
        if not runs:
            continue
        dt = runs[0]["dt"]
        dist[method_dir.name] = np.array([watch_distance(m) for m in runs])
        hits[method_dir.name] = np.array([attacks_so_far(m) for m in runs])
    if not dist:
        print(f"watch_distance: no finished runs under {root}", file=sys.stderr)
        return 2
    for method in ordered(dist):
        per_run = dist[method].mean(axis=1)
        print(f"{method:10s} distance target to nearest robot {per_run.mean():.3f} ± "
              f"{per_run.std(ddof=1):.3f} m, sensing attacks {hits[method][:, -1].mean():.1f}"
              f" ({len(per_run)} seeds)")
    t = dt * np.arange(next(iter(dist.values())).shape[1])
    fig = new_figure(11, 3.8)
    left, right = fig.subplots(1, 2)
    series_panel(left, t, {k: (v.mean(axis=0), v.std(axis=0, ddof=1)) for k, v in dist.items()},
                 "target to its nearest robot [m]")
    left.set_title("how close the targets are watched")
    left.legend(loc="upper left", fontsize=9)
    for method in ordered(hits):
        style, width, z = METHOD_LINES.get(method, ("-", 1.6, 2))
        right.plot(t, hits[method].mean(axis=0), color=METHOD_COLORS.get(method),
                   linestyle=style, linewidth=width, zorder=z, label=method)
    right.set_xlabel("time [s]")
    right.set_ylabel("sensing attacks so far (mean over seeds)")
    right.set_title("what staying out buys")
    fig.suptitle(f"{args.scenario}: mean over seeds")
    fig.tight_layout()
    print(save_png(fig, args.png))
    return 0


if __name__ == "__main__":
    sys.exit(main())
