"""Faults in lockstep are decided on the step, never on the machine's timing: the radio is
judged at the receiver from the fault list (LockstepRadio), and kills, freezes and thaws
fire at the step the world orders them. So a faulted lockstep run is the same run on an
idle and on a busy machine."""

from __future__ import annotations

import multiprocessing as mp

import pytest

from transport.gate import LockstepRadio, parse_fault

from runtime_util import rtt_run


def radio(*specs: str, seed: int = 1) -> LockstepRadio:
    return LockstepRadio([parse_fault(s) for s in specs], seed)


def test_a_cut_blocks_both_directions_only_inside_its_window():
    r = radio("cut:robot1@2+1")
    assert r.passes(1, 0, "meas", 19, 1.9) and r.passes(0, 1, "plan", 30, 3.0)
    assert not r.passes(1, 0, "meas", 20, 2.0) and not r.passes(0, 1, "plan", 29, 2.9)
    assert r.passes(0, 2, "plan", 25, 2.5)  # between others


def test_a_partition_blocks_only_across_its_sides():
    r = radio("partition:0,1|2,3@1+1")
    assert r.passes(0, 1, "meas", 10, 1.0) and r.passes(3, 2, "plan", 10, 1.0)
    assert not r.passes(1, 2, "meas", 10, 1.0) and not r.passes(2, 0, "estimate", 10, 1.0)


def test_drop_draws_are_pure_and_a_lost_publication_is_lost_to_every_receiver():
    a, b = radio("drop:robot1=0.5@0"), radio("drop:robot1=0.5@0")
    steps = range(400)
    out = [a.passes(1, 0, "meas", k, k * 0.1) for k in steps]
    assert out == [b.passes(1, 0, "meas", k, k * 0.1) for k in reversed(steps)][::-1]
    assert 150 < out.count(False) < 250  # about half, seeded
    # The sender's draw is per message: receivers 0 and 2 lose the same ones (robot 1's
    # incoming drops are another draw, per receiver).
    assert out == [a.passes(1, 2, "meas", k, k * 0.1) for k in steps]
    assert out != [a.passes(0, 1, "meas", k, k * 0.1) for k in steps]
    assert all(a.passes(0, 2, "meas", k, k * 0.1) for k in steps)
    other = radio("drop:robot1=0.5@0", seed=2)
    assert out != [other.passes(1, 0, "meas", k, k * 0.1) for k in steps]  # another seed


def _burn() -> None:
    while True:
        pass


def _identity(m: dict) -> list:
    pr = m["per_robot"]
    return [m["trace"], *([pr[r][f] for r in sorted(pr)] for f in ("mode", "leader", "term"))]


@pytest.mark.parametrize("scenario,fault", [
    ("sensing", "freeze:leader@3+0.3"),
    ("comm", "drop:robot1=0.6@2+1.5"),
])
def test_a_faulted_lockstep_run_is_the_same_run_on_a_busy_machine(tmp_path, scenario, fault):
    """It was not: how many steps a thawed robot missed depended on how long its session
    took to come back, and where a drop window's edge fell on how late a process ran."""
    args = ("--seed", "1", "--steps", "60", "--fault", fault, "--no-report", "--no-rerun")
    idle = rtt_run(scenario, tmp_path / "idle", *args)
    burners = [mp.get_context("spawn").Process(target=_burn, daemon=True) for _ in range(2)]
    for p in burners:
        p.start()
    try:
        busy = rtt_run(scenario, tmp_path / "busy", *args)
    finally:
        for p in burners:
            p.terminate()
    assert _identity(idle) == _identity(busy)
    # Under drops and a freeze too, the world moved every member where its report says.
    assert idle["moves_corrected"] == busy["moves_corrected"] == 0
    if fault.startswith("freeze"):
        (fired,) = idle["faults_fired"]
        modes = idle["per_robot"][str(fired["robot"])]["mode"]
        # out for exactly the freeze's steps (30, 31, 32), back at once
        assert [s for s, x in enumerate(modes) if x == "dead"] == [30, 31, 32]
