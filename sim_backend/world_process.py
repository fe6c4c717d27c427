"""`rtt world`: the simulated world and the referee, as their own process.

It publishes target truth and each robot's attack status every step (lockstep: once every
live robot has moved, by its coordinator's plan or as its report says; wall clock: every
dt), simulates the radio (which robots can reach each other, from jamming and injected
cuts), and records the metrics from the robots' reports. World keys are physics, not team
radio: no link gate touches them.

(Over 400 lines: one process's loop in two clocks, barrier to stop, with its fault orders
and recording; the lockstep moves live in `moves.py`, the metrics in `metrics.py`.)
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents import wire
from agents.runtime import BARRIER_WARN_S, StartupWait, quiet_gc
from coordinator.terms import displaces
from tracking.events import Event, zone_names
from tracking.methods import Method, ZoneKnowledge
from tracking.scenario import Scenario
from transport import keys
from transport.bus import Bus
from transport.config import SessionSettings
from transport.gate import Fault, LockstepRadio
from transport.codec import FOREIGN_WORLD, SPOOFED
from transport.mailbox import Mailbox
from transport.messages import (Control, FaultOrder, Health, RobotStatus, TargetTruth, Tick,
                                ZoneInfo)

from .metrics import MetricsRecorder, team_report
from .moves import PlanMoves
from .observer import NullObserver
from .radio import groups as radio_groups
from .world import World, recovery_events

log = logging.getLogger("rtt.world")

# After the last step: how long the world keeps saying stop while robots are still there.
STOP_GRACE_S = 2.0
# Lockstep: re-send a step's tick when no report came for this long (a message published
# before a link was fully up), and give up on a live robot that stays silent this long.
RESEND_S = 1.0
PATIENCE_S = 10.0


# Wall clock: a step is recorded this many ticks after it, so a report a little late is not
# lost. The mailbox keeps more steps than this.
WALL_RECORD_LAG = 3
# Reports are kept this many steps, so a world that fell behind still finds them.
WALL_KEEP_STEPS = 32
# Wall clock: ticks are never closer than this fraction of dt. A world that stalled (a
# busy machine) used to publish the ticks it owed back to back; every robot then had a
# fraction of its step to plan in, all planned alone, and the extra CPU kept the team
# behind for the rest of the run. Now the world's clock slips instead (as a simulator's
# real-time factor drops below 1) and catches up by at most 1 − MIN_TICK_GAP a step;
# metrics.json says how far it slipped.
MIN_TICK_GAP = 0.9


def tick_time(k: int, t0: float, dt: float, last_tick: float) -> float:
    """When tick k is due: on time (t0 + k·dt), or MIN_TICK_GAP·dt after the last tick went
    out (`last_tick`) if that is later."""
    on_time = t0 + k * dt
    return on_time if k == 0 else max(on_time, last_tick + MIN_TICK_GAP * dt)


@dataclass
class _Step:
    step: int
    truth: np.ndarray
    positions: dict[int, np.ndarray]
    events: list
    groups: list = field(default_factory=list)
    late: set = field(default_factory=set)  # live robots without a report by the next tick
    live: set = field(default_factory=set)  # robots alive at the step (lockstep: its order)


@dataclass
class WorldConfig:
    scenario: Scenario
    run: str
    settings: SessionSettings
    out: Path
    method: Method = Method.RESILIENT
    seed: int = 0
    clock: str = "sim"
    steps: int | None = None
    faults: list[Fault] = field(default_factory=list)
    # Draws the run (rtt passes a viz.Recorder); see observer.py.
    observer: object = field(default_factory=NullObserver)
    # A hardware run's real targets: a callable giving their N×2 positions now, or None
    # while it has none fresh (then the simulated targets move on from the last ones).
    truth_source: object = None


class WorldProcess:
    def __init__(self, cfg: WorldConfig):
        self.cfg = cfg
        self.sc = cfg.scenario
        self.ids = [r.id for r in self.sc.robots]
        self.world = World(self.sc, cfg.seed)
        self.steps = cfg.steps or self.sc.steps
        self.rec = MetricsRecorder(self.sc.name, Method(cfg.method).value, cfg.seed, self.sc.dt,
                                   self.steps, self.ids, source=self.sc.source)
        self.positions = {r.id: np.array(r.start, float) for r in self.sc.robots}
        self._pending: list[_Step] = []
        self._robot_rejected: dict[int, dict[str, int]] = {}  # by reason, as last reported
        self._spoofed_stop = ""  # a Control the world did not send, under its own incarnation
        # Process faults, as the world ordered them (the launcher carries them out): the
        # killed, and the frozen with the fault that froze them.
        self._killed: set[int] = set()
        self._frozen: dict[int, Fault] = {}
        self.viz = cfg.observer  # the Rerun recording, when rtt passes one
        # Lockstep: where a plan moved each robot, until its report says so itself.
        self.moves = PlanMoves(self.sc, LockstepRadio(cfg.faults, cfg.seed))

    def _active(self, kind: str, t: float):
        return [f for f in self.cfg.faults if f.kind == kind and f.at <= t + 1e-9
                and (f.until is None or t < f.until - 1e-9)]

    def cut_at(self, t: float) -> set[int]:
        return {f.robot for f in self._active("cut", t)}

    def sides_at(self, t: float) -> list[set[int]] | None:
        parts = self._active("partition", t)
        return [set(side) for side in parts[0].sides] if parts else None

    def _fault_events(self, k: int, t: float) -> list[Event]:
        """Faults that start within this step, logged against the robot they hit (a fault
        on the leader hits the coordinator of the largest group the world recorded last).
        Kills, freezes and thaws are ordered here (FaultOrder) for the launcher, which
        owns the processes: the world names the victim, so both agree on whom."""
        for robot, f in list(self._frozen.items()):
            if f.until is not None and f.until <= t + 1e-9:  # first step at or after its end
                self._thaw(k, robot)
        out = []
        for f in self.cfg.faults:
            if t - 1e-9 <= f.at < t + self.sc.dt - 1e-9:
                if f.kind == "partition":
                    out += [Event(k, i, "fault", f.kind) for side in f.sides for i in sorted(side)]
                    self.rec.faults_fired.append({"spec": f.spec, "step": k, "t": round(t, 6),
                                                  "robot": None})
                    continue
                robot = f.robot if f.target != "leader" else self._last_leader(k)
                if f.kind in ("kill", "freeze"):
                    if robot in self._killed or robot in self._frozen:
                        log.warning("step %d: %s hits nothing: robot %d is already %s", k,
                                    f.spec, robot, "dead" if robot in self._killed else "frozen")
                        continue
                    self._order(k, f.kind, robot)
                    if f.kind == "kill":
                        self._killed.add(robot)
                    else:
                        self._frozen[robot] = f
                out.append(Event(k, robot, "fault", f.kind))
                self.rec.faults_fired.append({"spec": f.spec, "step": k, "t": round(t, 6),
                                              "robot": robot})
        return out

    def _last_leader(self, k: int) -> int:
        """The coordinator of the largest group in the newest step before k that has
        reports (robot 0 before any): whom a fault on "leader" hits."""
        for s in range(k - 1, max(-1, k - 1 - self.box.keep), -1):
            reports = {i: r for i in self.ids if (r := self.box.get("report", i, s)) is not None}
            if reports:
                leader = team_report({i: wire.step_report(r) for i, r in reports.items()}).leader
                if leader >= 0:
                    return leader
        return 0

    def _order(self, k: int, action: str, robot: int) -> None:
        self.bus.publish(keys.world_fault(self.cfg.run), FaultOrder(k, action, robot,
                                                                   t=k * self.sc.dt))

    def _thaw(self, k: int, robot: int) -> None:
        """Order the thaw. Lockstep: then wait until the robot is back on the bus (its
        session may have lapsed while it was stopped and be reconnecting), so the steps it
        misses are the freeze's, not however long its reconnection took."""
        del self._frozen[robot]
        self._order(k, "thaw", robot)
        if self.cfg.clock == "sim":
            if not self.watcher.wait_for(lambda alive: ("robot", str(robot)) in alive,
                                         PATIENCE_S):
                log.warning("step %d: robot %d did not come back from its freeze", k, robot)

    def run(self) -> int:
        run = self.cfg.run
        with Bus(self.cfg.settings, run, keys.WORLD, alive=("world", 0), robots=self.ids) as bus:
            # world/control: the world never hears its own (remote origin only), so any
            # Control there is someone else's (`_admit`).
            bus.subscribe([keys.report_expr(run), f"{keys.prefix(run)}/robot/*/health",
                           keys.world_control(run)])
            if self.cfg.clock == "sim":  # the plans move the robots (moves.py)
                bus.subscribe([f"{keys.prefix(run)}/group/*/plan",
                               f"{keys.prefix(run)}/group/*/estimate"])
            self.bus, self.box = bus, Mailbox(bus, keep_steps=WALL_KEEP_STEPS,
                                               displaces=displaces, admit=self._admit)
            self.watcher = bus.watcher()
            try:
                self.viz.warm_up(self.ids)
                quiet_gc()
                self._barrier()
                self.viz.static_scene(self.sc.bounds, title=f"{self.sc.name} "
                                      f"{Method(self.cfg.method).value} seed {self.cfg.seed}")
                self._t0 = self._tick_at = time.monotonic()
                launched = os.environ.get("RTT_LAUNCHED_AT")
                if launched:
                    self.rec.startup_s = time.time() - float(launched)
                for k in range(self.steps):
                    if self._spoofed_stop:
                        self.rec.ended_early = f"step {k}: {self._spoofed_stop}"
                        log.error("ended at %s", self.rec.ended_early)
                        break
                    if self.cfg.clock == "wall":
                        self.box.wait(lambda: False, self._schedule(k))
                        self._tick_at = time.monotonic()
                    self._step(k)
                self._finish()
            finally:
                by_reason = dict(bus.rejected_by)
                for counts in self._robot_rejected.values():
                    for reason, n in counts.items():
                        by_reason[reason] = by_reason.get(reason, 0) + n
                self.rec.messages_rejected_by_reason = by_reason
                self.rec.messages_rejected += sum(by_reason.values())
                self.rec.moves_corrected = self.moves.corrected
                self.rec.write(self.cfg.out)
                self.viz.close()
                self._say_stop()
        return 0

    def _schedule(self, k: int) -> float:
        """When tick k goes out (wall clock); the slip is recorded."""
        at = tick_time(k, self._t0, self.sc.dt, self._tick_at)
        self.rec.clock_slip_s = max(0.0, max(at, time.monotonic()) - (self._t0 + k * self.sc.dt))
        self.rec.clock_slip_max_s = max(self.rec.clock_slip_max_s, self.rec.clock_slip_s)
        return at

    def _say_stop(self) -> None:
        """Tell every robot the run is over, and keep the session open until they have left
        (or a short while): closing right after publishing once lost the stop on a
        multi-host run."""
        run = self.cfg.run
        deadline = time.monotonic() + STOP_GRACE_S
        while time.monotonic() < deadline:
            self.bus.publish(keys.world_control(run), Control("stop", "run complete"))
            if self.watcher.wait_for(lambda alive: not any(r == "robot" for r, _ in alive), 0.2):
                return

    def _admit(self, key: str, msg) -> tuple[str, str] | None:
        """The world's filter on what reaches its mailbox: a Control is never the world's
        own (it hears only remote ones). Under another incarnation the robots drop it
        too (`transport.freshness.WorldPin`); under this world's own it was forged from
        what is on the wire: a stop the robots obey, so the run ends at once, saying so
        (a forged hello they ignore after start-up: counted, nothing more)."""
        if not isinstance(msg, Control):
            return None
        if msg.inc != self.bus.inc:
            return FOREIGN_WORLD, f"a Control {msg.command!r} from world incarnation {msg.inc}"
        if msg.command == "stop" and not self._spoofed_stop:
            self._spoofed_stop = (f"a Control {msg.command!r} the world did not send (seq "
                                  f"{msg.seq}, reason {msg.reason[:60]!r}) reached the team")
        return SPOOFED, "a Control under this world's incarnation that it did not send"

    def _barrier(self) -> None:
        wait = StartupWait()
        ready: set[int] = set()
        while ready != set(self.ids):
            if wait.expired():
                raise TimeoutError(f"start-up barrier: robots {sorted(set(self.ids) - ready)} "
                                   "never became ready")
            if wait.warn_now():
                log.warning("start-up: the world has waited %.0f s for robots %s to be ready; "
                            "its session: %s", BARRIER_WARN_S, sorted(set(self.ids) - ready),
                            self.bus.links())
            self.bus.publish(keys.world_control(self.cfg.run), Control("hello"))
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                msg = self.bus.recv(max(0.0, end - time.monotonic()))
                # Only the scenario's robots count: a ready Health from an id it lacks (a
                # stray or forged process) made the ready set one that could never match.
                if isinstance(msg, Health) and msg.ready and msg.robot in self.ids:
                    ready.add(msg.robot)

    def _publish_step(self, k: int, t: float, statuses, groups, cut) -> None:
        """Each robot's status carries the step's truth and its radio group: the one world
        message it needs. TargetTruth and Tick still go out, for observers and the launcher,
        after the statuses. Statuses go out in id order: sending the highest id first (the
        coordinator, most often the lowest, waits for the others anyway) measured no faster,
        and in wall clock it made a coordinator back from a jam the last to be heard, so
        its deputy planned without it (4 × 4, seed 0: 4 runs in 5 parted from memory)."""
        run, sc = self.cfg.run, self.sc
        truth = self.world.targets.tolist()
        group_of = {i: list(g) for g in groups for i in g}
        for s in statuses:
            revealed = ([ZoneInfo.from_zone(sc.sensing_zones[l], l) for l in s.new_sensing]
                        + [ZoneInfo.from_zone(sc.comm_zones[c], c) for c in s.new_comm])
            self.bus.publish(keys.world_status(run, s.robot),
                             RobotStatus(s.robot, k, s.sensing_attacked, s.comm_jammed,
                                         not s.comm_jammed and s.robot not in cut, revealed,
                                         truth, group_of.get(s.robot, [s.robot]),
                                         sorted(self._killed), t=t))
        self.bus.publish(keys.world_truth(run), TargetTruth(k, truth, t=t))
        self.bus.publish(keys.world_tick(run), Tick(k, groups, t=t))

    def _step(self, k: int) -> None:
        t = k * self.sc.dt
        t_step = time.perf_counter()  # a lockstep thaw's wait for the robot counts too
        lockstep = self.cfg.clock == "sim"
        self.box.advance(k)
        if lockstep and self._hits_someone(t):
            # A kill or a freeze stops its victim's process, and one on "leader" names the
            # victim from the last step's reports: both need every report of that step in.
            self._await_reports(k - 1)
        events = self._fault_events(k, t)
        alive_now = self.watcher.alive_ids("robot")
        if self.cfg.clock == "sim":
            # Lockstep: the world's orders decide, not when a token vanished: a robot is out
            # from the step its kill or freeze fired, back from the step of its thaw.
            alive_now = alive_now - self._killed - set(self._frozen)
        alive = np.array([i in alive_now for i in self.ids])
        self._latest_positions(k)
        if self.cfg.truth_source is not None:
            real = self.cfg.truth_source()
            if real is not None:
                self.world.targets = np.asarray(real, float)
        pos = np.array([self.positions[i] for i in self.ids])
        statuses = self.world.attack(pos, alive)
        cut = self.cut_at(t)
        jammed = {s.robot for s in statuses if s.comm_jammed}
        live_ids = [i for i in self.ids if alive[i]]
        groups = radio_groups(live_ids, jammed, cut, self.sides_at(t))
        self._pending.append(_Step(k, self.world.targets.copy(),
                                   {i: self.positions[i].copy() for i in self.ids},
                                   recovery_events(k, statuses) + events,
                                   [list(g) for g in groups], live=set(live_ids)))
        if self.cfg.clock == "sim":  # the dead and the frozen hear nothing
            statuses = [s for s in statuses if s.robot in alive_now]
        self._publish_step(k, t, statuses, groups, cut)
        got = self._collect(k, t, statuses, groups, cut, set(live_ids))
        if not lockstep:
            self._pending[-1].late = set(live_ids) - set(got)
        # Lockstep records a step during the next (`_collect`), once all its reports are
        # in; wall clock lets late reports in for a few ticks (never closer than
        # MIN_TICK_GAP·dt, so a few ticks are real time too).
        self._record_through(k - 1 if lockstep else k - WALL_RECORD_LAG)
        self.world.advance_targets()
        # The whole step, its recording included (it used to leave the recording out, which
        # made a lockstep step over Zenoh look ~0.3 ms shorter than the in-memory one's).
        self.rec.step_ms.append(1e3 * (time.perf_counter() - t_step))

    def _unreported(self, step: int, alive: set) -> list[int]:
        """Robots live at pending `step` (lockstep) and alive now whose report is not in."""
        st = next((p for p in self._pending if p.step == step), None)
        if st is None:
            return []
        return [i for i in st.live if i in alive and self.box.get("report", i, step) is None]

    def _await_reports(self, step: int) -> None:
        """Lockstep: until every report of `step` is in (or PATIENCE_S)."""
        self.box.wait(lambda: not self._unreported(step, self.watcher.alive_ids("robot")),
                      time.monotonic() + PATIENCE_S)

    def _hits_someone(self, t: float) -> bool:
        """A kill or freeze, or a fault on the leader, fires within the step at `t`."""
        return any(t - 1e-9 <= f.at < t + self.sc.dt - 1e-9
                   and (f.kind in ("kill", "freeze") or f.target == "leader")
                   for f in self.cfg.faults)

    def _record_through(self, step: int) -> None:
        while self._pending and self._pending[0].step <= step:
            self._record(self._pending.pop(0))

    def _latest_positions(self, k: int) -> None:
        """Where each robot is: the position in its newest report, or (lockstep) where the
        plan it follows moved it, if that is newer (of step k−1 in lockstep)."""
        for i in self.ids:
            for s in range(k - 1, max(-1, k - 1 - self.box.keep), -1):
                r = self.box.get("report", i, s)
                if r is not None:
                    self.positions[i] = np.array(r.position, float)
                    break
                moved = self.moves.after(i, s)
                if moved is not None:
                    self.positions[i] = moved
                    break

    def _record(self, st: "_Step") -> None:
        reports = {i: self.box.get("report", i, st.step) for i in self.ids}
        if self.cfg.clock == "sim":
            st.late = {i for i in st.live if reports[i] is None}
            self.moves.check(st.step, reports)
        for i, r in reports.items():
            if r is not None:
                held = self._robot_rejected.setdefault(i, {})
                # (a sender older than `rejected_by` gives only its total)
                counts = r.rejected_by or ({"unreported": r.rejected} if r.rejected else {})
                for reason, n in counts.items():
                    held[reason] = max(held.get(reason, 0), n)
                if i in st.late:
                    self.rec.late_reports[i] = self.rec.late_reports.get(i, 0) + 1
            elif i in st.late:  # alive at the step, and its report never came
                self.rec.late_reports[i] = self.rec.late_reports.get(i, 0) + 1
        raw = {i: r for i, r in reports.items() if r is not None}
        reports = {i: wire.step_report(r) for i, r in raw.items()}
        inside = sum(self.world.inside_any_zone(st.positions[i]) for i in st.live)
        self.rec.record_step(st.truth, reports, st.positions, inside, st.events, st.groups)
        t, est = st.step * self.sc.dt, team_report(reports).estimate if reports else None
        for i, r in raw.items():  # every robot is drawn from its report (agents record nothing)
            self.viz.robot_step(st.step, t, i, r.position, r.mode, reports[i].estimate.means,
                                reports[i].estimate.covs, r.solve_ms, r.plan_age_steps,
                                zone_names(ZoneKnowledge(frozenset(r.known_sensing),
                                                         frozenset(r.known_comm))),
                                r.leader in (i, -1))
            self.viz.events(st.step, t, reports[i].events, r.position, source=f"robot{i}")
        self.viz.world_step(st.step, t, st.truth, st.groups,
                            {"trace": self.rec.trace[-1], "mse": self.rec.mse[-1],
                             "nees": self.rec.nees[-1]}, positions=st.positions,
                            team_means=None if est is None else est.means,
                            team_covs=None if est is None else est.covs,
                            dead=[i for i in self.ids if i not in reports])
        self.viz.events(st.step, t, st.events)

    def _finish(self) -> None:
        """The last steps' reports, then record what is still pending."""
        if self._pending and self.cfg.clock == "wall":
            self.box.wait(lambda: False, self._tick_at + (WALL_RECORD_LAG + 1) * self.sc.dt)
        elif self._pending:
            self._await_reports(self._pending[-1].step)
        while self._pending:
            self._record(self._pending.pop(0))

    def _collect(self, k, t, statuses, groups, cut, live: set[int]) -> dict:
        """Wall clock: every live robot's report for step k that is in by the next tick.
        Lockstep: until every live robot has moved in step k (its report, or its
        coordinator's plan, `PlanMoves`) and every report of step k − 1 is in (recorded
        meanwhile); returns the reports of step k in so far."""
        box = self.box
        if self.cfg.clock == "wall":
            box.wait(lambda: all(box.get("report", i, k) for i in live),
                     max(self._t0 + (k + 1) * self.sc.dt,
                         self._tick_at + MIN_TICK_GAP * self.sc.dt))
        else:
            group_of = {i: g for g in groups for i in g}
            start = last_send = time.monotonic()
            # What has arrived is read before deciding: with the robots gone (they obeyed a
            # forged stop) nothing is waited for, and the loop below used to break before
            # its first pump, every step to the last, leaving that stop unread (CI, twice).
            box.pump(0)
            while True:
                alive = self.watcher.alive_ids("robot")
                unreported = [i for i in live if not box.get("report", i, k)]
                self.moves.update(k, t, group_of, unreported, self.positions,
                                  lambda c: box.get("plan", c, k))
                waiting = [i for i in unreported if i in alive and not self.moves.moved(i, k)]
                behind = self._unreported(k - 1, alive)
                if not behind and any(box.get("estimate", c, k) for c in self.ids):
                    # A coordinator is solving step k: a core is free to record step k − 1.
                    self._record_through(k - 1)
                if not waiting and not behind:
                    break
                now = time.monotonic()
                if now - start > PATIENCE_S:
                    log.warning("step %d: no report from %s; going on without", k,
                                sorted(set(waiting) | set(behind)))
                    break
                if now - last_send > RESEND_S:
                    self._publish_step(k, t, statuses, groups, cut)
                    last_send = now
                box.pump(0.05)
        return {i: box.get("report", i, k) for i in self.ids if box.get("report", i, k)}
