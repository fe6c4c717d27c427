"""`rtt agent`: one robot as its own OS process, talking to its team over Zenoh.

Per step it reads its status from the world (its attacks, the targets' truth in simulation,
its radio group), senses, publishes its measurement, and either coordinates (publishing the
plan and the group estimate) or applies the plan its coordinator sent it. Cut off, or
without a plan before the deadline, it plans alone with its own EKF.

Clocks: under `sim` (lockstep) the group is the one the world's simulated radio names and
every wait is for a message that will come (or for its sender's liveliness to vanish);
every member hears every measurement and all elect the same coordinator, as in the
in-memory run. Under `wall` only the robots that may have to coordinate listen to
measurements (`candidate`); the others publish theirs and take the newest-term plan that
names them. Every delivered message costs its receiver ~0.13 ms of CPU here, so "everyone
hears everyone" (M² deliveries a step) was most of the CPU at 16 robots and all of it at 32.

The module is the step's flow for both clocks, kept in one place so it reads top to
bottom (about 460 lines); who plans, who stands in and which plan wins are decided in
coordinator/ (`election`, `roles`, `terms`), and what came through the radio is looked up
in `team_inbox`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from coordinator.election import Choice, choose
from coordinator.group_step import MemberInput
from coordinator.terms import displaces, owner_of, pick_plan
from coordinator.roles import WallRoles
from tracking.dynamics import clip_command
from tracking.methods import Method
from tracking.scenario import Scenario
from transport import keys
from transport.bus import Bus
from transport.codec import STALE_TERM, Rejected
from transport.config import SessionSettings
from transport.gate import Fault, LinkGate, LockstepRadio
from transport.mailbox import Mailbox, Stopped
from transport.messages import GroupEstimate, Health, Plan, RobotStatus

from . import wire
from .backend import Backend
from .runtime import BARRIER_WARN_S, StartupWait, quiet_gc
from .team_inbox import TeamInbox
from .robot_core import LOCAL, Condition, RobotCore

log = logging.getLogger("rtt.agent")

# Fractions of dt after the status arrived: the coordinator plans with the measurements
# heard by the first; a member without a plan by the second holds its command (wall
# clock). The second leaves the member ~10 ms to act and report before the next tick; at
# 0.8 a tenth of the steps of a 16-robot team missed a plan that came 70–80 ms in.
MEAS_DEADLINE = 0.35
PLAN_DEADLINE = 0.9
# Lockstep waits are for messages that will come; this bounds a wait on a live but silent
# peer (e.g. under an injected drop) so the run degrades instead of hanging.
LOCKSTEP_PATIENCE_S = 3.0
# Start-up heartbeat. Every robot hears every other's: 16 robots at 10 Hz were 2 560
# deliveries a second while the team was still starting.
HEALTH_PERIOD_S = 0.25


@dataclass
class AgentConfig:
    scenario: Scenario
    robot: int
    run: str
    settings: SessionSettings
    method: Method = Method.RESILIENT
    seed: int = 0
    clock: str = "sim"
    faults: list[Fault] = field(default_factory=list)


class Agent:
    def __init__(self, cfg: AgentConfig, backend: Backend):
        self.cfg = cfg
        self.sc = cfg.scenario
        self.id = cfg.robot
        self.backend = backend
        self.core = RobotCore(self.sc, cfg.method, self.id)
        self._t = 0.0  # run time of the current step
        self._tick_mono = time.monotonic()
        self.gate = LinkGate(now=self._now, seed=cfg.seed * 1000 + self.id,
                             name=f"robot{self.id}", robot=self.id)
        for f in cfg.faults:
            if (f.kind in ("cut", "drop", "delay") and f.robot == self.id
                    or f.kind == "partition"):
                self.gate.schedule(f)
        self.radio = LockstepRadio(cfg.faults, cfg.seed)
        self.ids = [r.id for r in self.sc.robots]
        self.u_max = self.sc.robots[cfg.robot].u_max
        self._stale_seen: set[tuple] = set()
        # Wall clock: its part in the team (candidate, coordinator, deputy), judged from
        # what it heard and followed; the window is the liveliness lease in steps.
        self.window = max(1, math.ceil(cfg.settings.lease_ms / 1e3 / self.sc.dt))
        self.roles = WallRoles(self.id, self.ids, self.window)
        self.heard = self.roles.heard
        self._meas_subs: list = []
        self._seen_alive: set[int] = set()

    def _now(self) -> float:
        """Run time: the step's time plus what has elapsed since its status arrived."""
        return self._t + (time.monotonic() - self._tick_mono)

    # ------------------------------------------------------------------------------------
    def run(self) -> int:
        run = self.cfg.run
        lockstep = self.cfg.clock == "sim"
        # Lockstep sends every team message and judges the radio at the receiver
        # (LockstepRadio, in `_heard`); wall clock gates both ways, as a radio would.
        with Bus(self.cfg.settings, run, keys.robot_sender(self.id),
                 gate=None if lockstep else self.gate, alive=("robot", self.id),
                 robots=self.ids) as bus:
            prefix = keys.prefix(run)
            bus.subscribe([keys.world_control(run), keys.world_status(run, self.id),
                           f"{prefix}/robot/*/health", f"{prefix}/group/**"])
            self.bus, self.box = bus, Mailbox(bus, displaces=displaces)
            self.watcher = bus.watcher()
            self.inbox = TeamInbox(self.id, self.ids, self.box, self.watcher,
                                   self.radio if lockstep else None)
            if lockstep:
                self._listen(True)  # every member hears every measurement, as in memory
            else:
                self._candidate(0)
            try:
                self.core.warm_up()
                quiet_gc()
                self._barrier()
                step = -1
                while True:
                    status = self._next_status(step)
                    step = status.step
                    self._step(status)
            except Stopped:
                return 0

    def _listen(self, on: bool) -> None:
        """Subscribe to (or leave) the team's measurements and rejoins."""
        if on and not self._meas_subs:
            prefix = keys.prefix(self.cfg.run)
            self._meas_subs = self.bus.subscribe([f"{prefix}/robot/*/meas",
                                                  f"{prefix}/robot/*/rejoin"])
        elif not on and self._meas_subs:
            self.bus.unsubscribe(self._meas_subs)
            self._meas_subs = []

    def _health(self, ready: bool, step: int = 0) -> None:
        self.bus.publish(keys.robot_health(self.cfg.run, self.id),
                         Health(self.id, step, "nominal", self.core.plan_age,
                                sorted(self._heard_ids), self.core.term, ready, t=self._t))

    def _barrier(self) -> None:
        """Heartbeat until it hears the world and every teammate; the world starts the run
        once every robot says ready. Re-sent, since links come up pairwise at their pace."""
        self._heard_ids = {self.id}
        wait = StartupWait()
        world_heard = False
        while not wait.expired():
            ready = world_heard and self._heard_ids >= set(self.ids)
            if not ready and wait.warn_now():
                log.warning("start-up: robot %d has waited %.0f s for %s; its session: %s",
                            self.id, BARRIER_WARN_S,
                            ["robot %d" % i for i in sorted(set(self.ids) - self._heard_ids)]
                            + ([] if world_heard else ["the world"]), self.bus.links())
            self._health(ready)
            end = time.monotonic() + HEALTH_PERIOD_S
            while time.monotonic() < end:
                item = self.bus.recv_keyed(max(0.0, end - time.monotonic()))
                if item is None:
                    continue
                key, msg = item
                if isinstance(msg, Health):
                    self._heard_ids.add(msg.robot)
                elif getattr(msg, "command", None) == "hello":
                    world_heard = True
                elif isinstance(msg, RobotStatus):
                    self.box.store(key, msg)
                    return
                elif getattr(msg, "command", None) == "stop":
                    raise Stopped()
                else:
                    self.box.store(key, msg)
        raise TimeoutError("start-up barrier: the world or a teammate never answered")

    def _next_status(self, last: int) -> RobotStatus:
        """Lockstep: the next step's status. Wall clock: the newest one — a robot that fell
        behind skips the steps it missed rather than acting late on each of them."""
        while True:
            self.box.pump(0)
            got = [self.box.get("status", self.id, s)
                   for s in range(last + 1, self.box.latest_step + 1)]
            got = [t for t in got if t is not None]
            if got:
                return got[0] if self.cfg.clock == "sim" else got[-1]
            self.box.pump(0.5)
            if self.box.stopped:
                raise Stopped()

    # ------------------------------------------------------------------------------------
    def _step(self, status: RobotStatus) -> None:
        k = status.step
        self._t = status.t
        self._tick_mono = self.box.arrived.get(k, time.monotonic())
        self.box.advance(k)
        self.inbox.new_step(k, status.t)
        self._seen_alive |= self.watcher.alive_ids("robot")  # for `_lost`, every step
        cond = self._condition(status)
        self.heard.own_radio(k, cond.comm_ok)
        readings = self.backend.measurements(np.array(status.truth, float).reshape(-1, 2),
                                             cond.sensing_ok, self.core.handed)
        mine = self.core.sense(k, cond, self.backend.pose(), readings)
        command = self.core.alone(k) if mine is None else self._with_team(status, mine)
        # Never beyond the robot's speed limit, whoever planned it (a well-formed plan may
        # ask for up to 1e3 m/s): the report then says what was applied.
        command = clip_command(command, self.u_max)
        self.backend.apply(command)
        # The report carries all the world draws of this robot: a robot records nothing
        # for Rerun itself (importing Rerun and recording cost each of 16 robot processes
        # 1.2 s of start-up CPU and ~1.3 ms a step).
        self.bus.publish(keys.report(self.cfg.run, self.id),
                         wire.report(self.core.report(k), self.backend.pose(), command,
                                     self.bus.rejected_by, status.t, self.core.knowledge))

    def _condition(self, status: RobotStatus) -> Condition:
        """The world's verdict for this step; jamming closes this robot's radio. (Lockstep:
        the world's `link_up` already holds this robot's cuts, judged at the step's time.)"""
        self.gate.set_jammed(status.comm_jammed)
        link_up = status.link_up and (self.cfg.clock == "sim" or self.gate.link_up())
        return Condition(not status.sensing_attacked, link_up,
                         tuple(z.index for z in status.revealed if z.kind == "sensing"),
                         tuple(z.index for z in status.revealed if z.kind == "comm"))

    def _with_team(self, status: RobotStatus, mine: MemberInput) -> np.ndarray:
        """Send this robot's input, then coordinate or follow."""
        run, k, sc = self.cfg.run, status.step, self.sc
        if mine.to_merge is not None:
            self.bus.publish(keys.robot_rejoin(run, self.id), wire.rejoin(sc, mine, k, status.t))
        self.bus.publish(keys.robot_meas(run, self.id), wire.measurement(sc, mine, k, status.t))
        if self.cfg.clock == "sim":
            expected = set(status.group) - {self.id}
            heard = self.inbox.gather(k, expected, time.monotonic() + LOCKSTEP_PATIENCE_S)
            members = sorted([mine] + heard, key=lambda m: m.robot)
            choice = self.core.elect(k, members,
                                     choice=self._lockstep_choice(k, mine, expected, status))
        elif self._candidate(k):
            members, choice = self._elect_wall(k, mine)
        else:
            members, choice = [mine], None  # a plain member: the plan names its coordinator
        if choice is not None and choice.planner == self.id:
            out, term = self._plan_for(status, members)
            self.roles.follow(k, choice.owner, [m.robot for m in members])
            return self.core.follow(out.state, out.commands[self.id], term,
                                    out.handed.get(self.id, ()))
        leader = None if choice is None else choice.owner
        stand_in = self._stand_in(status, mine, leader)
        got = self._await_plan(choice, k)
        if got is None and stand_in is None:
            # It may have died after its measurement went out, before its plan did.
            stand_in = self._stand_in(status, mine, leader)
        if got is None and stand_in is not None:  # its own is the plan (it never hears it)
            out, term, ids = stand_in
            self.roles.follow(k, leader, ids)
            return self.core.follow(out.state, out.commands[self.id], term,
                                    out.handed.get(self.id, ()))
        if got is None:
            late = self._late_command(k)
            if self.cfg.clock == "wall" and self.roles.still_led(k, late is not None):
                return self.core.late(k, late)  # its coordinator is there, only late
            return self.core.alone(k, LOCAL, late)
        _, plan, est = got
        coordinator = owner_of(plan.term)  # a stand-in speaks for its term's coordinator
        self.roles.follow(k, coordinator, plan.members)
        if leader is None:
            self.core.join(coordinator, plan.members)
        return self.core.follow(wire.group_state(est), plan.commands[self.id], plan.term,
                                plan.handed.get(self.id, ()))

    def _plan_for(self, status: RobotStatus, members: list[MemberInput]):
        """Run the group step for `members` under this robot's current term and send the
        plan and the group estimate; (the group output, the term). The estimate goes out
        before the solve (it does not depend on the plan): a member then has it by the time
        the plan comes, which took one message's delay off every lockstep step."""
        run, k = self.cfg.run, status.step
        ids = [m.robot for m in members]
        term = self.core.term

        def send_estimate(state) -> None:
            self.bus.publish(keys.group_estimate(run, self.id),
                             wire.group_estimate(self.sc, term, ids, state, status.t))

        out = self.core.lead(k, members, self._lost(status), send_estimate)
        self.bus.publish(keys.group_plan(run, self.id),
                         wire.plan(term, k, ids, out.commands, out.plan.solve_ms, out.plan.ok,
                                   status.t, out.handed))
        return out, term

    def _stand_in(self, status: RobotStatus, mine: MemberInput, coordinator: int | None):
        """Wall clock, the deputy: when its coordinator's measurement of this step has not
        come by the coordinators' deadline (it is jammed, cut or frozen, or only late), or
        the coordinator is dead, the deputy plans the members it heard, under the
        coordinator's term, and sends that plan too. Members apply it only when the
        coordinator's own does not come in time (`plan_rank`), and it opens no term, so
        nobody's leader or fence changes. Returns (group output, term, member ids) when it
        stood in, else None.

        Why: every step a coordinator was jammed cost each member its plan, since nobody
        else planned until the coordinator had been silent for TAKEOVER_STEPS (needed so
        that a merely busy coordinator is not taken over): 9 such steps were nearly all the
        plans an 8 × 8 team beside a CPU-bound process lost (97.3 % on time)."""
        k = status.step
        if self.cfg.clock != "wall" or not self.roles.stands_in_for(coordinator, self.core.term):
            return None
        deadline = self._tick_mono + MEAS_DEADLINE * self.sc.dt
        silent = lambda: self.inbox.heard("meas", coordinator, k) is None  # noqa: E731
        gone = lambda: coordinator not in self.watcher.alive_ids("robot")  # noqa: E731
        self.box.wait(lambda: not silent(), deadline, gone)
        speaks = not silent() and not gone()
        if speaks and not self._behind(coordinator, mine, k):
            return None  # it speaks, and its state is current, so it plans
        alive = self.watcher.alive_ids("robot")
        away = set() if speaks else {coordinator}  # one that speaks is behind: planned for
        expected = self.heard.awaited(k, alive) - {self.id} - away
        heard = self.inbox.gather(k, expected, deadline,
                                  among=set(self.heard.view(k, alive)) - away)
        members = sorted([mine] + heard, key=lambda m: m.robot)
        out, term = self._plan_for(status, members)
        return out, term, [m.robot for m in members]

    def _lockstep_choice(self, k: int, mine: MemberInput, expected: set[int],
                         status: RobotStatus) -> Choice:
        """Lockstep: who plans, judged from every measurement that reached this robot's
        process, those its radio then lost included. It is the one control decision every
        member must make alike: judged on the measurements that got through, a member that
        lost its coordinator's measurement chose another planner and waited out the
        lockstep patience for a plan that robot never sent. (The data of a lost measurement
        is still lost: its sender is left out of the plan.)"""
        claims = {mine.robot: mine.claim()}
        for i in expected:
            m = self.box.get("meas", i, k)
            if m is not None:
                claims[i] = wire.claim(m)
        return choose(k, claims, set(status.lost))

    def _behind(self, coordinator: int, mine: MemberInput, k: int) -> bool:
        """Wall clock: the coordinator's measurement of step k holds an older group state
        than this robot's (it is back from a jam or a freeze): its deputy stands in once
        more, as coordinator.election.choose has it, and merges what it brings."""
        m = self.inbox.heard("meas", coordinator, k)
        return m is not None and m.state_step < mine.state_step

    def _lost(self, status: RobotStatus) -> set[int]:
        """Teammates that are dead (killed). Lockstep: those the world's status names, so
        the plan does not depend on when a liveliness token vanished. Wall clock: those
        that were alive and are not now (a robot whose token was never seen yet is not
        lost: at step 0 a token may still be on its way)."""
        if self.cfg.clock == "sim":
            return set(status.lost) - {self.id}
        return self._lost_ids()

    def _lost_ids(self) -> set[int]:
        """Wall clock: see `_lost`."""
        return self._seen_alive - self.watcher.alive_ids("robot") - {self.id}

    def _late_command(self, k: int):
        """Its command in the newest plan of the last two steps that named it but came too
        late to apply, if any (wall clock). Such a plan also counts as a coordinator that
        is still there: no reason to listen to measurements or to solve alone."""
        got = None if self.cfg.clock == "sim" else self.inbox.late_plan(k, self.core.accepts)
        if got is None:
            return None
        s, p = got
        self.roles.saw_late(s, p.term, p.members)
        return p.commands[self.id]

    # -- wall clock -------------------------------------------------------------------------
    def _candidate(self, k: int) -> bool:
        """Whether it listens to measurements this step (`WallRoles.candidate`)."""
        on = self.roles.candidate(k)
        self._listen(on)
        return on

    def _elect_wall(self, k: int, mine: MemberInput):
        """Wall clock, a candidate: the view is whoever was heard lately and is alive
        (HeardView), so a late message changes no view, and its lowest id coordinates.
        Lockstep's freshness rule (an up-to-date robot first) needs every robot to know
        every other's state at this step, which wall clock cannot promise: judged from
        late or missing measurements it named a different coordinator at every robot.
        Back within TAKEOVER_STEPS, a coordinator behind its deputy serves a step as a
        member (below); back after a takeover it leads again with its stale state, and the
        members send their newer estimate the next step (they see their state's tag
        missing from its `includes`)."""
        self.box.pump(0)
        self.inbox.note_heard(k, self.heard, self.window)
        alive = self.watcher.alive_ids("robot")
        view = self.heard.view(k, alive)
        leader = self.roles.coordinator(k, alive, lambda c: self.inbox.plans_from(c, k))
        members = [mine]
        choice = Choice(leader, leader)
        if leader == self.id:
            deadline = self._tick_mono + MEAS_DEADLINE * self.sc.dt
            members += self.inbox.gather(k, self.heard.awaited(k, alive) - {self.id},
                                         deadline, among=set(view))
            members.sort(key=lambda m: m.robot)
            if any(m.state_step > mine.state_step for m in members):
                # Back from a jam or a freeze with a stale state, and its deputy has stood
                # in for it meanwhile: it serves this step as a member of that stand-in
                # (the deputy sees it behind too, `_behind`). Taken over already, it leads
                # again at once, as the lowest id its view holds: the robot that took over
                # defers to that view, not to this rule, so deferring to the rule here left
                # each waiting for the other's plan for good.
                judged = choose(k, {m.robot: m.claim() for m in members}, self._lost_ids())
                if judged.stand_in and judged.owner == self.id:
                    choice = judged
        return members, self.core.elect(k, members, view=view, choice=choice)

    # -- both clocks ----------------------------------------------------------------------
    def _await_plan(self, choice: Choice | None,
                    k: int) -> tuple[int, Plan, GroupEstimate] | None:
        """(planner, plan, group estimate) for step k, the plan naming this robot: under
        `choice.owner`'s term from its planner, or (None: a wall-clock member) from whichever
        coordinator sends one, the newest term first. None when none came in time or its
        term is fenced off."""
        leader = None if choice is None else choice.owner
        if self.cfg.clock == "sim":
            deadline = time.monotonic() + LOCKSTEP_PATIENCE_S
            senders = [choice.planner]
        else:
            deadline = self._tick_mono + PLAN_DEADLINE * self.sc.dt
            # in wall clock also the deputy's stand-in for the coordinator (`_stand_in`)
            deputy = self.roles.deputy()
            senders = (self.ids if leader is None
                       else [leader] + ([deputy] if deputy is not None else []))

        def best(with_estimate: bool = False):
            heard = [(c, p) for c in senders if (p := self.inbox.heard("plan", c, k)) is not None
                     and (not with_estimate or self.inbox.heard("estimate", c, k) is not None)]
            pick, stale = pick_plan(heard, self.id, leader, self.core.accepts)
            for c, p in stale:
                self._stale(p, c)
            return pick

        def ready() -> bool:
            # A stand-in is kept until the deadline (the coordinator's own may still come),
            # unless the rule named it (lockstep, or a coordinator that knows it is behind).
            b = best(with_estimate=True)
            return b is not None and (owner_of(b[2].term) == b[1]
                                      or (choice is not None and b[1] == choice.planner))

        def gone() -> bool:
            # Never past the next step's status: waiting on made a robot late for every
            # step after (its measurement missed the next plan, so it waited again).
            if self.cfg.clock != "sim" and self.box.get("status", self.id, k + 1) is not None:
                return True
            if choice is None:
                return False
            if self.inbox.left_out(choice.planner, k, self.core.accepts):
                return True
            return choice.planner not in self.watcher.alive_ids("robot")

        self.box.wait(ready, deadline, gone)
        b = best(with_estimate=True)
        return None if b is None else (b[1], b[2], self.inbox.heard("estimate", b[1], k))

    def _stale(self, msg, sender: int) -> None:
        """A plan of an older term than this robot's view: dropped, counted, never applied."""
        key = (msg.KIND, msg.step, msg.seq)
        if key not in self._stale_seen:
            self._stale_seen.add(key)
            self.bus.counter.add(Rejected(STALE_TERM, f"term {msg.term} < {self.core.terms.fence}"))
            self.box.take(msg.KIND, sender, msg.step)
