"""A hostile peer on the bus: garbage, wrong versions, NaN, out-of-range values, spoofed
senders and stale terms on every key. Nobody crashes, every bad message is dropped and
counted, and the run's tracking is exactly that of an undisturbed run."""

from __future__ import annotations

import json
import math
import time

import msgpack

from transport import keys
from transport.codec import (BAD_COVARIANCE, KIND_MISMATCH, NON_FINITE, OUT_OF_RANGE, SPOOFED,
                             UNDECODABLE, VERSION, Decoder, Rejected, to_dict)
from transport.messages import Health, Measurement, Plan, Report, Tick

from runtime_util import Hostile, logs, rtt_run

STEPS = "120"


# A payload whose content is bad carries a sequence number no real sender has reached: it
# is rejected for that content, not as a replay (with seq=1 every copy after a real
# message was a replay whatever it held, and the NaN and range checks were never needed).
FRESH = 1 << 40


def hostile_cases(run: str) -> list[tuple[str, bytes, set[str | None]]]:
    """(key, bytes, the reasons a fresh Decoder may reject it for) for every kind of bad
    message on every key family; None: well-formed, dropped further up (the term fence,
    the world's roster)."""
    meas = to_dict(Measurement(0, 5, [0.0, 0.0], True, [(0, 1.0, 0.1)], src="robot/0",
                               seq=FRESH))
    plan = to_dict(Plan(0, 5, [0, 1], {0: [0.1, 0.0]}, 0.1, True, src="robot/0", seq=FRESH))
    tick = to_dict(Tick(5, [[0, 1]], src="world", seq=FRESH))
    report = to_dict(Report(0, 5, "nominal", 0, 1, [0], [[0, 0]], [[1, 0, 1]], 0.0, 0,
                            src="robot/0", seq=FRESH))
    pack = lambda d: msgpack.packb(d, use_bin_type=True)
    out = []
    every_key = [keys.world_tick(run), keys.world_truth(run), keys.world_status(run, 0),
                 keys.world_control(run), keys.report(run, 0)]
    every_key += [keys.robot_key(run, i, k) for i in (0, 1) for k in keys.ROBOT_KINDS]
    every_key += [keys.group_key(run, i, k) for i in (0, 1) for k in keys.GROUP_KINDS]
    for key in every_key:
        out.append((key, b"\x00\xffnot msgpack", {UNDECODABLE}))
        out.append((key, pack(dict(meas, v=99)), {VERSION, KIND_MISMATCH}))
    out += [
        (keys.robot_meas(run, 0), pack(dict(meas, position=[math.nan, 0.0])), {NON_FINITE}),
        (keys.robot_meas(run, 0), pack(dict(meas, position=[1e9, 0.0])), {OUT_OF_RANGE}),
        (keys.robot_meas(run, 0), pack(dict(meas, readings=[[0, -1.0, 0.1]])), {OUT_OF_RANGE}),
        (keys.robot_meas(run, 0), pack(dict(meas, src="robot/1")), {SPOOFED}),
        (keys.group_plan(run, 0), pack(dict(plan, commands={0: [math.inf, 0.0]})),
         {NON_FINITE}),
        (keys.group_plan(run, 0), pack(dict(plan, src="robot/1")), {SPOOFED}),
        # Well-formed, stale term 0, and a replayed sequence number: the term fence drops
        # it at the member (a fresh decoder accepts it).
        (keys.group_plan(run, 0), pack(dict(plan, seq=1)), {None}),
        (keys.world_tick(run), pack(dict(tick, src="robot/0")), {SPOOFED}),
        (keys.world_tick(run), pack(dict(tick, step=-3)), {OUT_OF_RANGE}),
        (keys.report(run, 0), pack(dict(report, covs=[[1.0, 2.0, 1.0]])), {BAD_COVARIANCE}),
        # Well-formed, from a robot id the scenario lacks, ready: the world's start-up
        # barrier waited for a ready set that could never match (issue #13).
        (keys.robot_health(run, 7), pack(to_dict(Health(7, 0, "nominal", 0, [7], 0, True,
                                                        src="robot/7", seq=1))), {None}),
    ]
    return out


def test_each_hostile_payload_is_rejected_for_its_own_reason():
    """Decoded with no history (so no replay check can stand in for a content check):
    deleting the NaN, range, covariance or sender check fails this test."""
    run = "r1-abc"
    for key, payload, reasons in hostile_cases(run):
        try:
            Decoder(run=run).decode(key, payload)
            got = None
        except Rejected as r:
            got = r.reason
        assert got in reasons, (key, payload[:60], got, reasons)


def test_hostile_peer_changes_nothing(tmp_path):
    clean = rtt_run("sensing", tmp_path / "clean", "--steps", STEPS)
    out = tmp_path / "attacked"
    sent = 0
    with Hostile(out, "sensing", "--steps", STEPS) as h:
        payloads = [(key, payload) for key, payload, _ in hostile_cases(h.run)]
        while h.proc.poll() is None:
            for key, payload in payloads:
                h.session.put(key, payload)
                sent += 1
            time.sleep(0.02)  # a steady stream of attacks, not a busy loop
        done = h.finish()
    assert done.returncode == 0, done.stderr + logs(out)
    attacked = json.loads((out / "metrics.json").read_text())
    assert sent > 100
    assert attacked["steps_completed"] == clean["steps_completed"] == int(STEPS)
    assert attacked["trace"] == clean["trace"]
    assert attacked["mse"] == clean["mse"]
    assert attacked["events"] == clean["events"]
    assert clean["messages_rejected"] == 0
    assert attacked["messages_rejected"] > 100
    # the phantom robot 7's Health, dropped by the world's roster (not by its barrier)
    assert attacked["messages_rejected_by_reason"].get("unknown_robot", 0) > 0
