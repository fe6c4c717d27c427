"""`rtt plan-bench`: planner solve time over warm-started solves of a moving random scenario."""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass

import numpy as np

from rtt.flags import horizon_error

SHAPES_ALL = ((2, 2), (4, 4), (8, 8), (16, 16), (32, 32))
DT = 0.1
Q_PROCESS = 0.05


@dataclass
class BenchScenario:
    """A seeded scenario: robots on the left, targets on the right, zones in between."""

    positions: np.ndarray
    targets: np.ndarray
    target_vel: np.ndarray
    prior_covs: np.ndarray
    half: float
    sensing: list
    comm: list


def make_scenario(robots: int, targets: int, sensing: int, comm: int,
                  seed: int) -> BenchScenario:
    from tracking.zones import CommZone, SensingZone

    rng = np.random.default_rng(seed)
    half = 2.0 + 0.5 * np.sqrt(max(robots, targets))
    pos = np.column_stack([rng.uniform(-half, -half / 3, robots),
                           rng.uniform(-0.8 * half, 0.8 * half, robots)])
    tgt = np.column_stack([rng.uniform(half / 3, 0.8 * half, targets),
                           rng.uniform(-0.8 * half, 0.8 * half, targets)])
    vel = np.column_stack([np.full(targets, -0.1), rng.normal(0, 0.05, targets)])

    def centre():
        return (float(rng.uniform(-half / 3, half / 3)), float(rng.uniform(-half, half) * 0.7))

    s_zones = [SensingZone(centre(), tuple(rng.uniform(0.1, 0.3, 2)), float(rng.uniform(0.2, 0.4)))
               for _ in range(sensing)]
    c_zones = [CommZone(centre(), tuple(rng.uniform(0.1, 0.3, 2)), float(rng.uniform(0.1, 0.3)))
               for _ in range(comm)]
    covs = np.tile(0.25 * np.eye(2), (targets, 1, 1))
    return BenchScenario(pos, tgt, vel, covs, half, s_zones, c_zones)


def plan_input(sc: BenchScenario, weights=None):
    """Every robot senses and plans around every zone; Q is the bench's (a horizon plan
    predicts the covariance between its stages with it)."""
    from tracking.planner import PlanInput, Weights

    m, n = len(sc.positions), len(sc.targets)
    return PlanInput(
        positions=sc.positions.copy(), u_max=np.ones(m),
        bounds=((-sc.half, sc.half), (-sc.half, sc.half)),
        active=np.ones(m, bool), can_sense=np.ones(m, bool), assignment=np.ones((m, n)),
        target_means=sc.targets.copy(), target_prior_covs=sc.prior_covs.copy(),
        sensing_zones=sc.sensing, comm_zones=sc.comm, eps_sensing=0.05, eps_comm=0.1,
        weights=weights or Weights(), process_noise=Q_PROCESS)


def advance(sc: BenchScenario, u: np.ndarray, rng: np.random.Generator, sensor) -> None:
    """Robots follow their plan; targets drift; covariances go through one EKF cycle."""
    from tracking.sensor import information_entries

    sc.positions = sc.positions + DT * u
    sc.targets = sc.targets + DT * sc.target_vel + rng.normal(0, 0.005, sc.targets.shape)
    np.clip(sc.targets, -sc.half, sc.half, out=sc.targets)
    d = sc.positions[:, None, :] - sc.targets[None, :, :]
    a, b, c = information_entries(d[..., 0], d[..., 1], sensor)
    info = np.linalg.inv(sc.prior_covs)
    info[:, 0, 0] += a.sum(0)
    info[:, 0, 1] += b.sum(0)
    info[:, 1, 0] += b.sum(0)
    info[:, 1, 1] += c.sum(0)
    sc.prior_covs = np.linalg.inv(info) + Q_PROCESS * np.eye(2)


def run_bench(robots: int, targets: int, sensing: int, comm: int, solves: int,
              seed: int, compiled: bool | None = None, horizon: int = 1) -> dict:
    """Solve times of the planner as the runtime runs it: with its iteration budget."""
    from tracking.planner import PlanShape, Planner, iteration_budget
    from tracking.sensor import SensorModel

    sensor = SensorModel()
    shape = PlanShape(robots, targets, sensing, comm, horizon)
    planner = Planner(shape, DT, sensor, compiled=compiled,
                      max_iter=iteration_budget(shape, DT))
    sc = make_scenario(robots, targets, sensing, comm, seed)
    rng = np.random.default_rng(seed + 1)
    ms, iters, fallbacks = [], [], 0
    for _ in range(solves):
        res = planner.solve(plan_input(sc))
        ms.append(res.solve_ms)
        iters.append(res.iterations)
        fallbacks += res.fallback
        advance(sc, res.u, rng, sensor)
    ms_a = np.array(ms)
    return {
        "robots": robots, "targets": targets, "sensing_zones": sensing, "comm_zones": comm,
        "horizon": horizon,
        "solves": solves, "seed": seed, "compiled": planner.compiled,
        "build_s": round(planner.build_seconds, 3),
        "median_ms": round(float(np.median(ms_a)), 3),
        "p95_ms": round(float(np.percentile(ms_a, 95)), 3),
        "max_ms": round(float(ms_a.max()), 3),
        "median_iter": float(np.median(iters)), "max_iter": int(max(iters)),
        "fallbacks": int(fallbacks),
    }


def _row(r: dict) -> str:
    return (f"{r['robots']:>3}x{r['targets']:<3} {r['horizon']:>2} "
            f"{r['sensing_zones']}s+{r['comm_zones']}c "
            f"{r['build_s']:>8.2f} {r['median_ms']:>9.3f} {r['p95_ms']:>9.3f} "
            f"{r['max_ms']:>9.3f} {r['median_iter']:>6.1f} {r['max_iter']:>5} "
            f"{r['fallbacks']:>5}  {'C' if r['compiled'] else 'VM'}")


_HEADER = ("shape    N  zones   build_s    med_ms    p95_ms    max_ms  med_it max_it "
           "fallb  code")


def handler(args: argparse.Namespace) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    for flag, value, least in (("--robots", args.robots, 1), ("--targets", args.targets, 1),
                               ("--solves", args.solves, 1), ("--seed", args.seed, 0),
                               ("--sensing-zones", args.sensing_zones, 0),
                               ("--comm-zones", args.comm_zones, 0)):
        if value < least:  # --robots 0 segfaulted inside CasADi
            print(f"rtt plan-bench: {flag}: must be at least {least}, got {value}",
                  file=sys.stderr)
            return 2
    problem = horizon_error(args.horizon)
    if problem:
        print(f"rtt plan-bench: {problem}", file=sys.stderr)
        return 2
    compiled = False if args.no_compile else True
    if args.all:
        shapes = [(m, n, 3, 2) for m, n in SHAPES_ALL]
    else:
        shapes = [(args.robots, args.targets, args.sensing_zones, args.comm_zones)]
    rows = []
    if not args.json:
        print(_HEADER, flush=True)
    for m, n, s, c in shapes:
        try:
            r = run_bench(m, n, s, c, args.solves, args.seed, compiled, args.horizon)
        except KeyboardInterrupt:
            print("rtt plan-bench: interrupted", file=sys.stderr)
            return 130
        rows.append(r)
        if not args.json:
            print(_row(r), flush=True)
    if args.json:
        print(json.dumps(rows if args.all else rows[0]))
    return 1 if any(r["fallbacks"] for r in rows) and args.strict else 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plan-bench", help="time the planner over warm-started solves",
        description="Builds a seeded random scenario of the given shape (robots left, targets "
        "right, every zone known and between them), runs K warm-started solves while robots "
        "follow their plans and targets drift, and reports build time, median/p95/max solve "
        "time, iterations and fallbacks. Each solve has the iteration budget the runtime "
        "gives that shape (tracking.planner.iteration_budget).")
    p.add_argument("--robots", type=int, default=4, help="robots M (default 4)")
    p.add_argument("--targets", type=int, default=4, help="targets N (default 4)")
    p.add_argument("--sensing-zones", type=int, default=3, help="sensing zone slots (default 3)")
    p.add_argument("--comm-zones", type=int, default=2, help="comm zone slots (default 2)")
    p.add_argument("--solves", type=int, default=300, help="warm-started solves (default 300)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    p.add_argument("--horizon", type=int, default=1,
                   help="control steps the plan looks ahead (default 1, the paper's planner)")
    p.add_argument("--json", action="store_true", help="print one JSON object (a list with --all)")
    p.add_argument("--all", action="store_true",
                   help="run 2x2, 4x4, 8x8, 16x16, 32x32 with 3 sensing + 2 comm zones")
    p.add_argument("--no-compile", action="store_true",
                   help="run the planner in CasADi's interpreter instead of compiled C")
    p.add_argument("--strict", action="store_true", help="exit 1 if any solve fell back")
    p.set_defaults(func=handler)


