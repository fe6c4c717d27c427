"""The zygote the launcher forks the team from: a child's exit status, its signals, its log
and its name reach the launcher as they would for `subprocess.Popen`, and nothing outlives
the zygote."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from rtt.zygote import Zygote

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="fork, prctl: Linux")


@pytest.fixture
def zygote():
    z = Zygote(dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    try:
        yield z
    finally:
        z.close()


def test_a_child_runs_the_command_and_its_exit_status_arrives(zygote, tmp_path):
    log = tmp_path / "ok.log"
    ok = zygote.spawn(["scenarios", "check", "sensing"], str(log), {})
    assert ok.wait(60) == 0
    assert "ok sensing" in log.read_text()
    bad = zygote.spawn(["scenarios", "check", "nonesuch"], str(tmp_path / "bad.log"), {})
    assert bad.wait(60) == 2 and bad.poll() == 2


def _waiting_robot(zygote, tmp_path, name="r"):
    """A robot that waits at the start-up barrier for a world that never comes."""
    return zygote.spawn(["agent", "--scenario", "sensing", "--run", f"zygote-{name}",
                         "--id", "1"], str(tmp_path / f"{name}.log"), {"RTT_RERUN": "off"})


def _gone(pid: int, timeout: float) -> bool:
    """Whether process `pid` (no child of ours) ends within `timeout`: a pidfd becomes
    readable when it does."""
    import select

    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], timeout)[0])
    finally:
        os.close(fd)


def test_a_killed_child_reports_the_signal_like_popen(zygote, tmp_path):
    child = _waiting_robot(zygote, tmp_path)
    assert child.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        child.wait(0.2)
    child.kill()
    assert child.wait(10) == -signal.SIGKILL


def test_a_child_is_named_for_its_command_from_birth(zygote, tmp_path):
    child = _waiting_robot(zygote, tmp_path)
    try:
        with open(f"/proc/{child.pid}/cmdline", "rb") as f:
            title = f.read().replace(b"\0", b" ").decode()
        assert title.startswith("rtt agent --id 1 ")  # the id first: the title is short
        with open(f"/proc/{zygote.proc.pid}/cmdline", "rb") as f:
            assert f.read().startswith(b"rtt zygote")
    finally:
        child.kill()
        child.wait(10)


def test_children_die_with_the_zygote(tmp_path):
    z = Zygote(dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    child = _waiting_robot(z, tmp_path)
    z.proc.kill()
    z.proc.wait()
    assert _gone(child.pid, 10.0), f"robot {child.pid} outlived its zygote"
    assert child.wait(10) == -signal.SIGKILL


SPAWNING_PARENT = """
import sys
from rtt.launcher import _spawn
child = _spawn(["agent", "--scenario", "sensing", "--run", "spawned-r", "--id", "1"],
               open(sys.argv[1], "w"), {"RTT_RERUN": "off"})
print(child.pid, flush=True)
sys.stdin.read()  # until the test kills this process
"""


def test_a_spawned_child_arms_its_own_death_with_its_launcher(tmp_path, monkeypatch):
    """`rtt.launcher._spawn` armed the child's death in a preexec_fn: Python run between
    fork and exec, which can deadlock the child of a parent with threads (the launcher
    holds a Zenoh session by then). The child now arms it itself, from its environment."""
    import rtt.launcher as launcher

    seen = {}
    monkeypatch.setattr(launcher.subprocess, "Popen", lambda *a, **kw: seen.update(kw))
    launcher._spawn(["scenarios"], None)
    assert "preexec_fn" not in seen and seen["env"]["RTT_DIE_WITH"] == str(os.getpid())
    monkeypatch.undo()

    parent = subprocess.Popen([sys.executable, "-c", SPAWNING_PARENT, str(tmp_path / "r.log")],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    parent.kill()
    parent.wait()
    assert _gone(child, 10.0), f"spawned robot {child} outlived its launcher"
