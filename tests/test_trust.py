"""Well-formed messages that must not hang, stop or split a team (issue #13), each sent by
a client that follows docs/protocol.md into a real `rtt run`: a sequence number pushed to
the top of its range, a forged world stop, a second process claiming a live robot's id,
messages from robot ids the scenario lacks."""

from __future__ import annotations

import json
import subprocess
import sys

import msgpack

from transport import keys
from transport.codec import Decoder, Rejected, UNKNOWN_ROBOT, to_dict
from transport.freshness import SEQ_GAP
from transport.messages import Control, Health, Measurement, Report

from runtime_util import ENV, Hostile, logs, rtt_run

TOP = (1 << 63) - 1  # the largest seq the doc allows


def _same_tracking(a: dict, b: dict) -> None:
    assert a["steps_completed"] == b["steps_completed"]
    assert a["trace"] == b["trace"]
    assert a["events"] == b["events"]


def _rejected(m: dict) -> dict:
    return m.get("messages_rejected_by_reason", {})


def test_a_sequence_number_at_the_top_of_its_range_poisons_no_sender(tmp_path):
    """Real messages re-sent with seq 2⁶³−1, under the sender's own incarnation and under
    a new one: before incarnations and the gap rule, each was adopted as the sender's last
    seq, and every later real message on that key was dropped as a replay (a robot then
    waited for its status for good)."""
    clean = rtt_run("sensing", tmp_path / "clean", "--steps", "80")
    with Hostile(tmp_path / "attacked", "sensing", "--steps", "80") as h:
        subjects = {"world/status/0", "robot/0/meas", "robot/1/meas", "group/0/plan"}
        while subjects:  # the first of each from step 5 on, in whatever order they come
            key, d = h.wait_for(lambda k, d: d.get("step", -1) >= 5 and any(
                k.endswith(s) for s in subjects))
            subjects -= {s for s in subjects if key.endswith(s)}
            h.put(key, dict(d, seq=TOP))  # its own incarnation: a gap, refused
            h.put(key, dict(d, seq=TOP, inc=d["inc"] ^ 1))  # "a restart": accepted, alone
        done = h.finish()
    assert done.returncode == 0, done.stderr + logs(tmp_path / "attacked")
    attacked = json.loads((tmp_path / "attacked" / "metrics.json").read_text())
    _same_tracking(attacked, clean)
    assert _rejected(attacked).get(SEQ_GAP, 0) >= 4
    assert _rejected(attacked).get("replay", 0) == 0


def test_a_forged_world_stop_ends_nothing(tmp_path):
    """A Control stop from a "world" that is not the run's (another incarnation) is dropped
    and counted by every robot; the run goes on to its last step as if undisturbed. Before,
    the robots obeyed it and the run ended at the step it came."""
    clean = rtt_run("sensing", tmp_path / "clean", "--steps", "80")
    with Hostile(tmp_path / "attacked", "sensing", "--steps", "80") as h:
        key, status = h.wait_for(lambda k, d: "/world/status/" in k and d.get("step") == 20)
        forged = to_dict(Control("stop", "forged", src="world", seq=status["seq"] + 1,
                                 inc=status["inc"] ^ 1))
        h.put(keys.world_control(h.run), forged)
        done = h.finish()
    assert done.returncode == 0, done.stderr + logs(tmp_path / "attacked")
    attacked = json.loads((tmp_path / "attacked" / "metrics.json").read_text())
    _same_tracking(attacked, clean)
    assert _rejected(attacked).get("foreign_world", 0) >= 1


def test_a_stop_the_world_did_not_send_makes_the_run_exit_non_zero_and_say_so(tmp_path):
    """The same stop forged under the world's own incarnation (sniffed from its statuses)
    gets through to the robots, which leave; the world saw the stop too (it never hears
    its own), so `rtt run` exits 1 naming it instead of 0 with part of the steps."""
    with Hostile(tmp_path / "attacked", "sensing", "--steps", "300") as h:
        key, status = h.wait_for(lambda k, d: "/world/status/" in k and d.get("step") == 20)
        h.put(keys.world_control(h.run), to_dict(Control(
            "stop", "forged", src="world", seq=status["seq"] + 1_000, inc=status["inc"])))
        done = h.finish()
    assert done.returncode == 1, done.stderr
    line = [x for x in done.stderr.splitlines() if "stop" in x and "did not send" in x]
    assert line, done.stderr
    m = json.loads((tmp_path / "attacked" / "metrics.json").read_text())
    assert m["steps_completed"] < 300 and "did not send" in m["ended_early"]


def test_a_second_process_claiming_a_live_robots_id_is_refused_and_changes_nothing(tmp_path):
    """A second `rtt agent --id 0` while robot 0 runs: refused at start-up with one line
    naming the id, exit 2. Before, its higher seq made the world and robot 1 drop the real
    robot 0's messages as replays."""
    out = tmp_path / "run"
    with Hostile(out, "sensing", "--steps", "100", "--clock", "wall") as h:
        h.wait_for(lambda k, d: "/world/status/" in k and d.get("step") == 2)
        cfg = tmp_path / "zenoh.json5"
        cfg.write_text(json.dumps({"mode": "client", "connect": {
            "endpoints": [f"tcp/127.0.0.1:{h.port}"]}, "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}}}))
        dup = subprocess.run([sys.executable, "-m", "rtt.cli", "agent", "--scenario", "sensing",
                              "--run", h.run, "--zenoh", str(cfg), "--id", "0", "--clock",
                              "wall"], env=ENV, capture_output=True, text=True, timeout=60)
        done = h.finish()
    assert dup.returncode == 2, dup.stderr
    lines = [x for x in dup.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "robot 0" in lines[0] and "already" in lines[0], dup.stderr
    assert done.returncode == 0, done.stderr + logs(out)
    m = json.loads((out / "metrics.json").read_text())
    assert m["steps_completed"] == 100
    assert not any("dead" in per["mode"] for per in m["per_robot"].values())
    assert _rejected(m).get("replay", 0) == 0


def test_messages_from_a_robot_the_scenario_lacks_are_rejected_and_counted():
    run = "r1-abc"
    d = Decoder(run=run, robots={0, 1})
    phantom = [
        (keys.robot_health(run, 7), Health(7, 0, "nominal", 0, [7], 0, True, src="robot/7",
                                           seq=1)),
        (keys.report(run, 7), Report(7, 5, "nominal", 0, 1, [7], [[0, 0]], [[1, 0, 1]], 0.0,
                                     0, src="robot/7", seq=1)),
        (keys.robot_meas(run, 7), Measurement(7, 5, [0.0, 0.0], True, [], src="robot/7",
                                              seq=1)),
    ]
    for key, msg in phantom:
        payload = msgpack.packb(to_dict(msg), use_bin_type=True)
        try:
            d.decode(key, payload)
            reason = None
        except Rejected as r:
            reason = r.reason
        assert reason == UNKNOWN_ROBOT, key
        assert Decoder(run=run).decode(key, payload).robot == 7  # no roster: no such check
    assert d.counter.snapshot()[UNKNOWN_ROBOT] == 3


def test_a_forged_plan_never_drives_a_robot_past_its_speed_limit(tmp_path):
    """Unsecured, a well-formed plan under a higher term is obeyed (identity is the TLS
    deployment's job), but what a robot applies is clipped to its scenario's speed: a
    plan may ask for up to 1e3 m/s. Reports say what was applied."""
    from coordinator.terms import TERM_ID_BITS
    from tracking.scenario import load_scenario

    u_max = load_scenario("sensing").robots[1].u_max
    with Hostile(tmp_path / "attacked", "sensing", "--steps", "80") as h:
        key, plan = h.wait_for(lambda k, d: k.endswith("/group/0/plan") and d.get("step") == 10)
        for k in range(12, 40):
            h.put(key, dict(plan, step=k, term=plan["term"] + (1 << TERM_ID_BITS),
                            commands={i: [50.0, -50.0] for i in plan["members"]},
                            seq=plan["seq"] + 10_000 + k, inc=plan["inc"] ^ 1))
        commands = []
        while True:
            try:
                key, d = h.wait_for(lambda k, d: "/report/" in k, timeout=30)
            except AssertionError:  # the run ended
                break
            commands.append((d["robot"], d["step"], d["command"]))
            if d["step"] >= 60:
                break
        done = h.finish()
    assert done.returncode == 0, done.stderr
    assert any(12 <= k < 40 for _, k, _ in commands)
    too_fast = [(r, k, c) for r, k, c in commands if max(abs(c[0]), abs(c[1])) > u_max + 1e-9]
    assert not too_fast, too_fast[:5]
