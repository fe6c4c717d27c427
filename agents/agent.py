"""`rtt agent`: one robot as its own OS process, talking to its team over Zenoh.

Per step it reads the world's tick (truth and its attack status in simulation), senses,
publishes its measurement to its group, elects the coordinator with its peers, and either
coordinates (publishing the plan and the group estimate) or applies its coordinator's plan.
Cut off, or without a plan before the deadline, it plans alone with its own EKF.

Clocks: under `sim` (lockstep) the group is the one the world's simulated radio names in
the tick and every wait is for a message that will come (or for its sender's liveliness to
vanish); under `wall` the group is whoever was heard by the measurement deadline and the
plan must arrive by the plan deadline, or the robot plans alone.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from coordinator.group_step import MemberInput
import viz
from tracking.methods import Method
from tracking.scenario import Scenario
from transport import keys
from transport.bus import Bus
from transport.codec import STALE_TERM, Rejected
from transport.config import SessionSettings
from transport.gate import Fault, LinkGate
from transport.mailbox import Mailbox, Stopped
from transport.messages import Health, Measurement, Plan, Rejoin, RobotStatus, Tick

from . import wire
from .backend import Backend
from .robot_core import LOCAL, Condition, RobotCore

log = logging.getLogger("rtt.agent")

# Fractions of dt after the tick: the coordinator plans with the measurements heard by the
# first; a member without a plan by the second plans alone (wall clock).
MEAS_DEADLINE = 0.35
PLAN_DEADLINE = 0.8
# Lockstep waits are for messages that will come; this bounds a wait on a live but silent
# peer (e.g. under an injected drop) so the run degrades instead of hanging.
LOCKSTEP_PATIENCE_S = 3.0
# Generous: 16 robot processes building their planners on 2 cores take over a minute.
BARRIER_TIMEOUT_S = 300.0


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
        self._t = 0.0  # run time of the current tick
        self._tick_mono = time.monotonic()
        self.gate = LinkGate(now=self._now, seed=cfg.seed * 1000 + self.id,
                             name=f"robot{self.id}", robot=self.id)
        for f in cfg.faults:
            if (f.kind in ("cut", "drop", "delay") and f.robot == self.id
                    or f.kind == "partition"):
                self.gate.schedule(f)
        self.ids = [r.id for r in self.sc.robots]
        self._verdicts: dict[tuple[str, int, int], bool] = {}
        self._stale_seen: set[tuple] = set()
        self.viz = viz.Recorder.from_env(f"robot{self.id}", zones=viz.zone_table(self.sc))

    def _now(self) -> float:
        """Run time: the tick's time plus what has elapsed since it arrived."""
        return self._t + (time.monotonic() - self._tick_mono)

    # ------------------------------------------------------------------------------------
    def run(self) -> int:
        run = self.cfg.run
        lockstep = self.cfg.clock == "sim"
        with Bus(self.cfg.settings, run, keys.robot_sender(self.id), gate=self.gate,
                 alive=("robot", self.id), gate_inbound=not lockstep) as bus:
            bus.subscribe([keys.world_tick(run), keys.world_truth(run), keys.world_control(run),
                           keys.world_status(run, self.id), *keys.team_exprs(run)])
            self.bus, self.box = bus, Mailbox(bus)
            self.watcher = bus.watcher()
            try:
                self._barrier()
                step = -1
                while True:
                    tick = self._next_tick(step)
                    step = tick.step
                    self._step(tick)
            except Stopped:
                return 0
            finally:
                self.viz.close()

    def _health(self, ready: bool, step: int = 0) -> None:
        self.bus.publish(keys.robot_health(self.cfg.run, self.id),
                         Health(self.id, step, "nominal", self.core.plan_age,
                                sorted(self._heard_ids), self.core.term, ready, t=self._t))

    def _barrier(self) -> None:
        """Heartbeat until it hears the world and every teammate; the world starts the run
        once every robot says ready. Re-sent, since links come up pairwise at their pace."""
        self._heard_ids = {self.id}
        deadline = time.monotonic() + BARRIER_TIMEOUT_S
        world_heard = False
        while time.monotonic() < deadline:
            ready = world_heard and self._heard_ids >= set(self.ids)
            self._health(ready)
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                item = self.bus.recv_keyed(max(0.0, end - time.monotonic()))
                if item is None:
                    continue
                key, msg = item
                if isinstance(msg, Health):
                    self._heard_ids.add(msg.robot)
                elif getattr(msg, "command", None) == "hello":
                    world_heard = True
                elif isinstance(msg, Tick):
                    self.box.store(key, msg)
                    return
                elif getattr(msg, "command", None) == "stop":
                    raise Stopped()
                else:
                    self.box.store(key, msg)
        raise TimeoutError("start-up barrier: the world or a teammate never answered")

    def _next_tick(self, last: int) -> Tick:
        """Lockstep: the next tick. Wall clock: the newest one — a robot that fell behind
        skips the steps it missed rather than acting late on each of them."""
        while True:
            self.box.pump(0)
            got = [self.box.get("tick", None, s) for s in range(last + 1, self.box.latest_step + 1)]
            got = [t for t in got if t is not None]
            if got:
                tick = got[0] if self.cfg.clock == "sim" else got[-1]
                ok = self.box.wait(lambda: self._world_inputs(tick.step) is not None,
                                   time.monotonic() + LOCKSTEP_PATIENCE_S)
                if ok:
                    return tick
                log.warning("robot %d: tick %d without truth/status; skipped", self.id, tick.step)
                last = tick.step
                continue
            self.box.pump(0.5)
            if self.box.stopped:
                raise Stopped()

    def _world_inputs(self, step: int):
        truth = self.box.get("truth", None, step)
        status = self.box.get("status", self.id, step)
        return None if truth is None or status is None else (truth, status)

    # ------------------------------------------------------------------------------------
    def _step(self, tick: Tick) -> None:
        k = tick.step
        self._t, self._tick_mono = tick.t, time.monotonic()
        self.box.advance(k)
        self._verdicts = {key: v for key, v in self._verdicts.items() if key[2] >= k}
        truth, status = self._world_inputs(k)
        cond = self._condition(status)
        readings = self.backend.measurements(np.array(truth.positions, float), cond.sensing_ok)
        mine = self.core.sense(k, cond, self.backend.pose(), readings)
        command = self.core.alone(k) if mine is None else self._with_team(tick, mine)
        self.backend.apply(command)
        report, pose = self.core.report(k), self.backend.pose()
        self.bus.publish(keys.report(self.cfg.run, self.id),
                         wire.report(report, pose, command, self.bus.rejected, tick.t))
        # After the report, so the world's wait for it never includes recording.
        self.viz.robot_step(k, tick.t, self.id, pose, report.mode, report.estimate.means,
                            report.estimate.covs, report.solve_ms, report.plan_age_steps,
                            viz.zone_names(self.core.knowledge), report.leader in (self.id, -1))
        self.viz.events(k, tick.t, report.events, pose)

    def _condition(self, status: RobotStatus) -> Condition:
        """The world's verdict for this step; jamming closes this robot's radio."""
        self.gate.set_jammed(status.comm_jammed)
        return Condition(not status.sensing_attacked, status.link_up and self.gate.link_up(),
                         tuple(z.index for z in status.revealed if z.kind == "sensing"),
                         tuple(z.index for z in status.revealed if z.kind == "comm"))

    def _with_team(self, tick: Tick, mine: MemberInput) -> np.ndarray:
        """Send this robot's input, elect with the members heard, coordinate or follow."""
        run, k, sc = self.cfg.run, tick.step, self.sc
        if mine.rejoin is not None:
            self.bus.publish(keys.robot_rejoin(run, self.id), wire.rejoin(sc, mine, k, tick.t))
        self.bus.publish(keys.robot_meas(run, self.id), wire.measurement(sc, mine, k, tick.t))
        members = sorted([mine] + self._gather(tick), key=lambda m: m.robot)
        leader = self.core.elect(k, members)
        if leader == self.id:
            out = self.core.lead(k, members)
            ids = [m.robot for m in members]
            self.bus.publish(keys.group_plan(run, self.id),
                             wire.plan(self.core.term, k, ids, out.commands, out.plan.solve_ms,
                                       out.plan.ok, tick.t))
            self.bus.publish(keys.group_estimate(run, self.id),
                             wire.group_estimate(sc, self.core.term, ids, out.state, tick.t))
            return self.core.follow(out.state, out.commands[self.id])
        got = self._await_plan(leader, k)
        if got is None:
            return self.core.alone(k, LOCAL)
        plan, est = got
        return self.core.follow(wire.group_state(est), plan.commands[self.id])

    def _expected(self, tick: Tick) -> set[int]:
        for g in tick.groups:
            if self.id in g:
                return set(g) - {self.id}
        return set()

    def _gather(self, tick: Tick):
        """The other members' inputs for this step."""
        k = tick.step
        if self.cfg.clock == "sim":
            expected = self._expected(tick)
            deadline = time.monotonic() + LOCKSTEP_PATIENCE_S
        else:
            expected = set(self.ids) - {self.id}
            deadline = self._tick_mono + MEAS_DEADLINE * self.sc.dt

        def complete(i: int) -> bool:
            m = self._heard("meas", i, k)
            return m is not None and (not m.rejoin or self._heard("rejoin", i, k) is not None)

        def gone() -> bool:
            alive = self.watcher.alive_ids("robot")
            return all(complete(i) or i not in alive for i in expected)

        self.box.wait(lambda: all(complete(i) for i in expected), deadline, gone)
        out = []
        for i in sorted(expected):
            if complete(i):
                m: Measurement = self._heard("meas", i, k)
                rj: Rejoin | None = self._heard("rejoin", i, k) if m.rejoin else None
                out.append(wire.member_input(m, rj))
        return out

    def _await_plan(self, leader: int, k: int):
        if self.cfg.clock == "sim":
            deadline = time.monotonic() + LOCKSTEP_PATIENCE_S
        else:
            deadline = self._tick_mono + PLAN_DEADLINE * self.sc.dt

        def plan_ok() -> bool:
            p = self._heard("plan", leader, k)
            if p is not None and p.term < self.core.term:
                self._stale(p)
                return False
            return p is not None and self._heard("estimate", leader, k) is not None

        self.box.wait(plan_ok, deadline, lambda: leader not in self.watcher.alive_ids("robot"))
        p: Plan | None = self._heard("plan", leader, k)
        if p is None or self.id not in p.commands or p.term < self.core.term:
            # A plan of an older term, or none in time: this robot plans alone.
            return None
        est = self._heard("estimate", leader, k)
        return (p, est) if est is not None else None

    def _stale(self, msg) -> None:
        """A plan of an older term than this robot's view: dropped, counted, never applied."""
        key = (msg.KIND, msg.step, msg.seq)
        if key not in self._stale_seen:
            self._stale_seen.add(key)
            self.bus.counter.add(Rejected(STALE_TERM, f"term {msg.term} < {self.core.term}"))
            self.box.take(msg.KIND, int(msg.src.split("/")[1]), msg.step)

    def _heard(self, kind: str, sender: int, k: int):
        """A team message of step k from `sender`, if it came through this robot's radio.

        Lockstep judges the radio at the step the message belongs to (once per message, so
        a drop fault draws once), not at whatever moment it happened to arrive.
        """
        m = self.box.get(kind, sender, k)
        if m is None or self.cfg.clock != "sim":
            return m
        verdict = self._verdicts.get((kind, sender, k))
        if verdict is None:
            family = keys.group_key if kind in keys.GROUP_KINDS else keys.robot_key
            verdict = self.gate.allow_in(family(self.cfg.run, sender, kind), self._t)
            self._verdicts[(kind, sender, k)] = verdict
        return m if verdict else None
