"""Fault-injection campaigns (`rtt chaos`): seeded nemesis schedules, run as real processes,
each run checked against the invariants of recovery. Pure of the command line:
`rtt.chaos_cmd` parses flags and draws the progress bar; `rtt.chaos_report` writes the
summary and figures.

A campaign is a list of `ChaosRun`s drawn from one seed (`draw_campaign`), so the same
command always means the same runs, and a rerun into the same directory skips the runs
whose verdict is on disk. Each run is one `rtt run` (world + one process per robot) with
its `--fault`s; its verdict (`judge`) compares its metrics.json with the in-memory run of
the same scenario and seed, the fault-free reference (lockstep equals it exactly; after a
kill, that of the survivors).

Invariants (a violation names the run and the one-line `rtt run` that reproduces it):
- `incomplete`: the run exits 0 and the world ran every step.
- `orphan`: no process of the run outlives it.
- `split`: once every fault window is over (+ lease + SETTLE_STEPS) and the radio's groups
  have not changed for as long, every connected set of live robots follows one leader of
  its own, under one term. (Natural jamming by comm zones changes the groups too, and the
  start of the run forms the first group: both get the same settling time, since healing
  from them is the same mechanism.)
- `no_plan`: no live robot goes more than one step without a report (a plan, nominal or
  local). Killed robots from their kill, frozen ones while frozen (and, in wall clock, for
  the lease after their thaw, while their session comes back) are not live.
- `trace`: 5 s after the last fault ended (a kill: after it fired), the trace averaged over
  one second is within 2× the fault-free run's over the same second. After a kill the
  fault-free run is that of the survivors (`survivors`): they measure the dead robots'
  targets with fewer sensors, so the whole team's level is out of their reach (a 3-robot
  team that lost one sat at 2.3–2.6× it, one robot left of two at 7×, steady, with every
  robot in one group and every target measured).
- `nees`: from the last fault's end to the run's end, the median NEES is at most twice the
  fault-free run's plus 2 (the filter's own dimension: a consistent filter sits at 2, and
  the paper's EKF is over-confident even fault-free, issue #14). The median, not the mean:
  that EKF gives rare one-step spikes when a robot passes close to a target (NEES 35 at
  0.1 m, #14), and one step at 303 made a run's mean 7.5 against 2.1 fault-free while its
  median was 1.65 against 1.49. A recovery gone wrong (an estimate merged twice, a stale
  one kept) is wrong for many steps, and moves the median.

Its size (about 600 lines): the draw, the judge and the runner of a campaign share
`ChaosRun` and `Verdict` and are read together; the command line and the report are
`chaos_cmd` and `chaos_report`.
"""

from __future__ import annotations

import json
import math
import os
import random
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from transport.config import DEFAULT_LEASE_MS
from transport.gate import parse_fault

# Steps after a fault window (beyond the lease) before the team must be one group again.
SETTLE_STEPS = 3
TRACE_AFTER_S = 5.0  # the trace check starts this long after the last fault
TRACE_WINDOW_S = 1.0  # and averages over this long
TRACE_FACTOR = 2.0
NEES_FACTOR, NEES_SLACK = 2.0, 2.0
# Fault kinds, and which run in which clock. A delay is a pass in lockstep (the lockstep
# radio has no time to delay by), so it is drawn for wall-clock runs only.
KINDS = ("kill", "freeze", "cut", "drop", "partition", "delay")
LOCKSTEP_KINDS = KINDS[:-1]
# Nemesis timing (seconds of run time): faults start in [FIRST_S, LAST_START_S]; each lasts
# shorter or longer than the lease, as often as not; the run is long enough for the trace
# check after the latest possible end.
FIRST_S, LAST_START_S = 1.0, 6.0
SHORT_S, LONG_S = (0.1, 0.4), (0.6, 3.0)
DEFAULT_STEPS = 150
RUN_TIMEOUT_S = 300.0


@dataclass(frozen=True)
class ChaosRun:
    id: str  # "l007" (lockstep) or "w003" (wall clock): its directory under runs/
    scenario: str  # a shipped name or a scenario file
    robots: int
    seed: int
    clock: str  # sim | wall
    steps: int
    faults: tuple[str, ...]

    @classmethod
    def of(cls, d: dict) -> "ChaosRun":
        """From its dict (a verdict's or campaign.json's `run`; JSON made `faults` a list)."""
        return cls(**{**d, "faults": tuple(d["faults"])})

    def command(self) -> str:
        """The one line that reproduces this run."""
        words = ["rtt", "run", self.scenario, "--seed", str(self.seed), "--steps",
                 str(self.steps), "--clock", self.clock]
        for f in self.faults:
            words += ["--fault", f]
        return shlex.join(words)


# ---------------------------------------------------------------------------------------
# The nemesis
# ---------------------------------------------------------------------------------------


def _duration(rng: random.Random) -> float:
    lo, hi = SHORT_S if rng.random() < 0.5 else LONG_S
    return round(rng.uniform(lo, hi), 1)


def _target(rng: random.Random, robots: int, leader_ok: bool = True) -> str:
    if leader_ok and rng.random() < 0.5:
        return "leader"
    return f"robot{rng.randrange(robots)}"


def _sides(rng: random.Random, robots: int) -> str:
    """Every robot on one of 2 (or, with 3+ robots, sometimes 3) non-empty sides."""
    n = 3 if robots >= 3 and rng.random() < 0.4 else 2
    ids = list(range(robots))
    rng.shuffle(ids)
    cuts = sorted(rng.sample(range(1, robots), n - 1))
    parts = [sorted(ids[a:b]) for a, b in zip([0, *cuts], [*cuts, robots])]
    return "|".join(",".join(map(str, p)) for p in parts)


def draw_fault(rng: random.Random, kind: str, robots: int) -> str:
    at = round(rng.uniform(FIRST_S, LAST_START_S), 1)
    if kind == "kill":
        return f"kill:{_target(rng, robots)}@{at}"
    d = _duration(rng)
    if kind == "freeze":
        return f"freeze:{_target(rng, robots)}@{at}+{d}"
    who = _target(rng, robots, leader_ok=False)
    if kind == "cut":
        return f"cut:{who}@{at}+{d}"
    if kind == "drop":
        return f"drop:{who}={rng.choice((0.3, 0.6, 0.9))}@{at}+{d}"
    if kind == "delay":
        return f"delay:{who}={rng.choice((50, 200))}ms@{at}+{d}"
    if kind == "partition":
        return f"partition:{_sides(rng, robots)}@{at}+{d}"
    raise ValueError(f"unknown fault kind {kind!r}")


def draw_schedule(rng: random.Random, first_kind: str, robots: int, kinds: tuple[str, ...],
                  most: int = 3) -> tuple[str, ...]:
    """1–`most` faults, the first of `first_kind` (so a campaign covers every kind), the
    others of any kind; at most one kill (teams have 2 robots or more, so one survives);
    starts drawn independently, so faults overlap as often as not."""
    out = [draw_fault(rng, first_kind, robots)]
    for _ in range(rng.randrange(most)):
        kind = rng.choice([k for k in kinds if k != "kill" or not any(
            f.startswith("kill") for f in out)])
        out.append(draw_fault(rng, kind, robots))
    return tuple(sorted(out, key=lambda f: parse_fault(f).at))


def draw_campaign(seed: int, lockstep: int, wall: int, teams: list[tuple[str, int]],
                  steps: int = DEFAULT_STEPS) -> list[ChaosRun]:
    """`lockstep` + `wall` runs, each on one of `teams` ((scenario, robots), drawn
    uniformly). Every fault kind leads some run of each clock, in a seeded order."""
    rng = random.Random(seed)
    out = []
    for clock, count, kinds in (("sim", lockstep, LOCKSTEP_KINDS), ("wall", wall, KINDS)):
        order = list(kinds)
        rng.shuffle(order)
        for n in range(count):
            scenario, size = rng.choice(teams)
            out.append(ChaosRun(f"{'w' if clock == 'wall' else 'l'}{n:03d}", scenario, size,
                                rng.randrange(1000), clock, steps,
                                draw_schedule(rng, order[n % len(order)], size, kinds)))
    return out


def min_steps(dt: float) -> int:
    """Steps a run needs for the trace check after the latest fault a schedule can end."""
    return math.ceil((LAST_START_S + LONG_S[1] + TRACE_AFTER_S + TRACE_WINDOW_S) / dt - 1e-9)


# ---------------------------------------------------------------------------------------
# Fault windows, read back from what the run says fired
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Window:
    kind: str
    spec: str
    robot: int | None  # whom it hit (None: a partition)
    start: int  # the step it fired
    end: int  # the first step it no longer acts (a kill: its start; the team heals from it)
    was_leader: bool = False  # it hit the team's coordinator of the step before


def windows(m: dict) -> list[Window]:
    dt, out = m["dt"], []
    for f in m.get("faults_fired", []):
        fault = parse_fault(f["spec"])
        k = int(f["step"])
        if fault.kind == "kill" or fault.until is None:
            end = k if fault.kind == "kill" else m["steps"]
        else:
            end = max(k + 1, math.ceil(fault.until / dt - 1e-9))
        led = m["team_leader"][k - 1] if k > 0 else -1
        out.append(Window(fault.kind, f["spec"], f["robot"], k, end,
                          f["robot"] is not None and f["robot"] == led))
    return out


def _not_live(m: dict, ws: list[Window], lease_steps: int) -> dict[int, set[int]]:
    """Per robot, the steps it is not expected to report: after its kill, while frozen
    (and in wall clock the lease after, while its session comes back)."""
    wall = m.get("run", {}).get("clock") == "wall"
    out: dict[int, set[int]] = {int(i): set() for i in m["per_robot"]}
    for w in ws:
        if w.kind == "kill":
            out[w.robot] |= set(range(w.start, m["steps"]))
        elif w.kind == "freeze":
            out[w.robot] |= set(range(w.start, min(m["steps"], w.end + (lease_steps if wall
                                                                        else 0))))
    return out


# ---------------------------------------------------------------------------------------
# The verdict
# ---------------------------------------------------------------------------------------


@dataclass
class Verdict:
    run: dict
    command: str
    violations: list[dict] = field(default_factory=list)  # {invariant, step?, detail}
    recoveries: list[dict] = field(default_factory=list)  # {kind, spec, s}: fault end → one group
    failovers: list[dict] = field(default_factory=list)  # {signal, s}: coordinator killed/stopped
    trace_ratio: float | None = None
    nees: dict | None = None
    wall_s: float | None = None
    thaw_ms: list[float] = field(default_factory=list)  # lockstep: wall time of each thaw step
    # What the run left besides its metrics, kept so a verdict can be judged again
    # (`rejudge`) when the rules change, without running again.
    exit: int | None = None
    stderr: str = ""
    orphans: list[int] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def group_split(m: dict, s: int) -> list[dict]:
    """At step s: each radio group whose reporting members do not follow one leader of
    theirs under one term."""
    pr, out = m["per_robot"], []
    for g in m["radio_groups"][s]:
        seen = [(pr[str(i)]["leader"][s], pr[str(i)]["term"][s]) for i in g
                if pr[str(i)]["mode"][s] != "dead"]
        if not seen:
            continue
        leaders = {l for l, _ in seen}
        if len(g) == 1:
            ok = leaders <= {-1, g[0]}
        else:
            ok = len(leaders) == 1 and next(iter(leaders)) in g and len({t for _, t in seen}) == 1
        if not ok:
            out.append({"group": g, "leaders": sorted(leaders),
                        "terms": sorted({t for _, t in seen})})
    return out


def settled(m: dict, ws: list[Window], settle: int) -> list[bool]:
    """Per step: no fault acting or settling, and the radio's groups unchanged for `settle`
    steps."""
    n = len(m["radio_groups"])
    # The start is a change of groups too: the team forms its first one (in wall clock a
    # robot may miss the first plan's deadline while every process warms up).
    ok = [s >= settle for s in range(n)]
    for w in ws:
        for s in range(w.start, min(n, w.end + settle)):
            ok[s] = False
    canon = [sorted(map(tuple, g)) for g in m["radio_groups"]]
    for s in range(1, n):
        if canon[s] != canon[s - 1]:
            for u in range(s, min(n, s + settle)):
                ok[u] = False
    return ok


def _mean(xs: Iterable) -> float | None:
    vals = [x for x in xs if x is not None]
    return float(np.mean(vals)) if vals else None


def judge(run: ChaosRun, m: dict | None, base: dict, rc: int, err: str, orphans: list[int],
          lease_ms: int = DEFAULT_LEASE_MS) -> Verdict:
    """The verdict on one run: its metrics `m` (None if it wrote none) against the
    fault-free `base` (the in-memory run of the same scenario and seed)."""
    v = Verdict(asdict(run), run.command(), exit=rc, stderr=err.strip()[-2000:],
                orphans=list(orphans))
    bad = v.violations
    if orphans:
        bad.append({"invariant": "orphan", "detail": f"processes {orphans} outlived the run"})
    # Every step must have happened; not every step needs a report (a frozen last
    # survivor leaves steps nobody reports, and the run goes on).
    if m is None or rc != 0 or len(m["trace"]) != m["steps"]:
        done = None if m is None else len(m["trace"])
        bad.append({"invariant": "incomplete",
                    "detail": f"exit {rc}, {done} of {run.steps} steps: {err.strip()[-300:]}"})
        if m is None:
            return v
    dt = m["dt"]
    lease_steps = max(1, math.ceil(lease_ms / 1e3 / dt))
    settle = lease_steps + SETTLE_STEPS
    ws = windows(m)
    n = len(m["radio_groups"])
    # split (each step's splits serve the invariant and the recovery times below)
    splits = [group_split(m, s) for s in range(n)]
    for s, ok in enumerate(settled(m, ws, settle)):
        if ok:
            bad += [{"invariant": "split", "step": s, "detail": x} for x in splits[s]]
    # no_plan
    off = _not_live(m, ws, lease_steps)
    for i, r in m["per_robot"].items():
        run_len = 0
        for s, mode in enumerate(r["mode"]):
            if s in off[int(i)] or mode != "dead":
                run_len = 0
                continue
            run_len += 1
            if run_len == 2:
                bad.append({"invariant": "no_plan", "step": s,
                            "detail": f"robot {i} without a report for 2 steps"})
    # recoveries and failovers
    ok_at = [not x for x in splits]
    for w in ws:
        nxt = min([u.start for u in ws if u.start > w.end] + [n])
        back = next((s for s in range(w.end, nxt) if ok_at[s]), None)
        # Overlapping faults heal together: the recovery is the one of the last to end.
        still = any(u is not w and u.kind != "kill" and u.start <= w.end < u.end for u in ws)
        if back is not None and w.kind != "kill" and not still:
            v.recoveries.append({"kind": w.kind, "spec": w.spec,
                                 "s": round((back - w.end) * dt, 3)})
        series = m.get("step_ms", {}).get("series", [])
        if w.kind == "freeze" and m.get("run", {}).get("clock") != "wall" and w.end < len(series):
            v.thaw_ms.append(round(series[w.end], 1))  # the world waited for it to come back
        if w.was_leader and w.kind in ("kill", "freeze"):
            # The largest group's coordinator is another robot (whether every group agrees
            # at that step is the `split` check's business, not this timing's), while the
            # victim is out: a thawed coordinator may take its place back, and a team with
            # nobody else connected (all others cut) has nothing to fail over to.
            until = nxt if w.kind == "kill" else min(nxt, w.end)
            new = next((s for s in range(w.start, until)
                        if m["team_leader"][s] not in (-1, w.robot)), None)
            if new is not None:
                v.failovers.append({"signal": "SIGKILL" if w.kind == "kill" else "SIGSTOP",
                                    "s": round((new - w.start) * dt, 3)})
    # trace and nees, after the last fault
    last = max([w.end for w in ws], default=0)
    a = last + round(TRACE_AFTER_S / dt)
    b = a + round(TRACE_WINDOW_S / dt)
    if b <= min(n, len(base["trace"])):
        got, ref = _mean(m["trace"][a:b]), _mean(base["trace"][a:b])
        if got is None:
            bad.append({"invariant": "trace", "step": a, "detail": "nobody reported"})
        else:
            v.trace_ratio = round(got / ref, 4)
            if got > TRACE_FACTOR * ref:
                bad.append({"invariant": "trace", "step": a,
                            "detail": f"trace {got:.3g} is {got / ref:.2f}× the fault-free "
                                      f"{ref:.3g} ({TRACE_AFTER_S:g} s after the last fault)"})
    run_nees = [x for x in m["nees"][last:] if x is not None]
    ref_nees = [x for x in base["nees"][last:n] if x is not None]
    if run_nees and ref_nees:
        got, ref = float(np.median(run_nees)), float(np.median(ref_nees))
        v.nees = {"run": round(got, 3), "fault_free": round(ref, 3),
                  "run_mean": round(float(np.mean(run_nees)), 3),
                  "fault_free_mean": round(float(np.mean(ref_nees)), 3)}
        if got > NEES_FACTOR * ref + NEES_SLACK:
            bad.append({"invariant": "nees", "step": last,
                        "detail": f"median NEES {got:.2f} after the last fault, fault-free "
                                  f"{ref:.2f}"})
    return v


# ---------------------------------------------------------------------------------------
# Running one
# ---------------------------------------------------------------------------------------


def _alive(pid: int) -> bool:
    """A process that exists and is not a zombie (a zombie has exited)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def orphans_of(out: Path) -> list[int]:
    try:
        pids = json.loads((out / "pids.json").read_text())
    except (OSError, ValueError):
        return []
    every = [pids.get("world"), *pids.get("robots", {}).values()]
    return [int(p) for p in every if p is not None and _alive(int(p))]


def execute(run: ChaosRun, out: Path, timeout: float = RUN_TIMEOUT_S,
            scenario: str | None = None) -> Verdict:
    """One run as a user would type it (plus --out and quiet flags), then its verdict.
    `scenario`: where the scenario file is on this machine, if not at `run.scenario` (a
    cluster worker gets a copy); the verdict still names the campaign's path."""
    target = out / "runs" / run.id
    here = replace(run, scenario=scenario) if scenario else run
    cmd = [sys.executable, "-m", "rtt.cli", *shlex.split(here.command())[1:], "--out",
           str(target), "--force", "--quiet", "--no-report", "--no-rerun"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the launcher stops its children
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        err = f"timed out after {timeout:g} s; {err}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    wall = time.perf_counter() - t0
    try:
        m = json.loads((target / "metrics.json").read_text())
    except (OSError, ValueError):
        m = None
    v = judge(run, m, reference(out, here, m), proc.returncode, err or "", orphans_of(target))
    v.wall_s = round(wall, 2)
    return v


# ---------------------------------------------------------------------------------------
# The campaign
# ---------------------------------------------------------------------------------------


@dataclass
class CampaignResult:
    verdicts: list[Verdict] = field(default_factory=list)
    ran: int = 0
    skipped: int = 0
    interrupted: bool = False

    @property
    def failed(self) -> list[str]:
        """Runs with a violation (what the progress bar counts as failed)."""
        return [v.run["id"] for v in self.verdicts if v.violations]


def verdict_path(out: Path, run: ChaosRun) -> Path:
    return out / "runs" / run.id / "verdict.json"


def load_verdict(out: Path, run: ChaosRun) -> Verdict | None:
    try:
        d = json.loads(verdict_path(out, run).read_text())
        if ChaosRun.of(d["run"]) != run:  # another campaign's run
            return None
        return Verdict(**d)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def survivors(sc, dead: set[int]):
    """`sc`'s team without the `dead` robots (renumbered 0..S−1), each target that no
    survivor tracks given to the survivor that starts nearest it: what the survivors of a
    kill can track, fault-free. (One robot left with two robots' targets cannot be near
    both: its trace sat at 7× the 2-robot team's, steady, every target measured.)"""
    from tracking.scenario import parse_scenario, scenario_to_dict

    d = scenario_to_dict(sc)
    keep = [r for r in d["robots"] if r["id"] not in dead]
    rows = [list(d["assignment"][r["id"]]) for r in keep]
    for j, t in enumerate(d["targets"]):
        if not any(row[j] for row in rows):
            near = min(range(len(keep)), key=lambda i: math.dist(keep[i]["start"], t["start"]))
            rows[near][j] = 1
    for new, r in enumerate(keep):
        r["id"] = new
    d.update(robots=keep, assignment=rows, faults=[],
             name=f"{d['name']}-without-{'-'.join(map(str, sorted(dead)))}")
    return parse_scenario(d, sc.source)


def reference(out: Path, run: ChaosRun, m: dict | None) -> dict:
    """The fault-free run a faulted one is judged against: the in-memory run of the same
    scenario and seed (lockstep equals it), of the survivors only if the run killed any
    (`survivors`). Cached under DIR/fault-free/."""
    from rtt.bench import write_atomic
    from rtt.memory_run import run_memory
    from tracking.scenario import load_scenario

    sc = load_scenario(run.scenario)
    dead = {f["robot"] for f in (m or {}).get("faults_fired", []) if f["spec"].startswith("kill")}
    if dead and len(dead) < len(sc.robots):
        sc = survivors(sc, dead)
    path = out / "fault-free" / f"{sc.name}-s{run.seed}-{run.steps}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    from rtt.plan_build_cmd import prebuild

    prebuild(sc, say=lambda text: None)  # a survivors' shape may be new to this machine
    ref = run_memory(sc, "resilient", run.seed, run.steps).to_dict()
    write_atomic(path, json.dumps(ref))
    return ref


def _work(job: tuple[ChaosRun, str]) -> Verdict:
    from rtt.bench import write_atomic

    run, out = job
    out = Path(out)
    v = execute(run, out)
    write_atomic(verdict_path(out, run), json.dumps(v.to_dict()))
    return v


def rejudge(runs: list[ChaosRun], out: Path) -> list[Verdict]:
    """Every verdict on disk judged again from its run's files (the rules may have changed
    since); runs without a verdict are left out."""
    from rtt.bench import write_atomic

    got = []
    for r in runs:
        old = load_verdict(out, r)
        if old is None:
            continue
        try:
            m = json.loads((out / "runs" / r.id / "metrics.json").read_text())
        except (OSError, ValueError):
            m = None
        v = judge(r, m, reference(out, r, m), old.exit or 0,
                  old.stderr, old.orphans)
        v.wall_s = old.wall_s
        write_atomic(verdict_path(out, r), json.dumps(v.to_dict()))
        got.append(v)
    return got


def pending(runs: list[ChaosRun], out: Path) -> tuple[CampaignResult, list[ChaosRun]]:
    """(the verdicts already on disk, as a result with them skipped; the runs still to do)."""
    res, todo = CampaignResult(), []
    for r in runs:
        v = load_verdict(out, r)
        if v is None:
            todo.append(r)
        else:
            res.verdicts.append(v)
            res.skipped += 1
    return res, todo


def run_campaign(runs: list[ChaosRun], out: Path, jobs: int = 1,
                 progress: Callable[[int, int, CampaignResult], None] | None = None
                 ) -> CampaignResult:
    """Runs what has no verdict yet: lockstep runs `jobs` at a time, then wall-clock runs
    one at a time (two wall-clock teams side by side on a small machine would be a load
    test, not a fault test). Ctrl-C stops after the runs in flight are killed; the
    verdicts on disk stay."""
    import multiprocessing as mp

    from rtt.bench import _worker_init

    res, todo = pending(runs, out)
    total = len(runs)
    if progress:
        progress(res.skipped, total, res)
    for clock, width in (("sim", max(1, jobs)), ("wall", 1)):
        batch = [(r, str(out)) for r in todo if r.clock == clock]
        if not batch:
            continue
        pool = mp.get_context("spawn").Pool(min(width, len(batch)), initializer=_worker_init)
        try:
            for v in pool.imap_unordered(_work, batch):
                res.verdicts.append(v)
                res.ran += 1
                if progress:
                    progress(res.ran + res.skipped, total, res)
            pool.close()
        except KeyboardInterrupt:
            res.interrupted = True
            pool.terminate()
            return res
        finally:
            pool.join()
    order = {r.id: n for n, r in enumerate(runs)}
    res.verdicts.sort(key=lambda v: order.get(v.run["id"], 0))
    return res
