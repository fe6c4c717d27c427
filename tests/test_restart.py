"""A process whose Zenoh session is stuck opening restarts itself (rtt.restart).

The stall it answers (zenoh#2581, a deadlock of zenoh's routing under link churn) cannot be
produced on demand, so the watchdog is driven by an open that blocks, and the restart by
calling the stall handler in a real process that holds a live session.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading

import pytest

import rtt
from runtime_util import ENV
from transport import session as session_mod
from transport.config import free_tcp_port, loopback_settings


@pytest.fixture
def stall_handlers(monkeypatch):
    fired = threading.Event()
    monkeypatch.setattr(session_mod, "_open_stalled", [fired.set])
    monkeypatch.setattr(session_mod, "OPEN_STALL_S", 0.2)
    return fired


def test_an_open_stuck_past_the_bound_calls_the_stall_handler(stall_handlers, monkeypatch):
    release = threading.Event()

    def stuck_open(_cfg):
        release.wait(10)  # as zenoh's open blocked on its deadlocked tables
        raise RuntimeError("released")

    monkeypatch.setattr(session_mod.zenoh, "open", stuck_open)
    worker = threading.Thread(target=lambda: pytest.raises(
        RuntimeError, session_mod.open_session, loopback_settings(None), "r1", ("robot", 0)))
    worker.start()
    try:
        assert stall_handlers.wait(5), "a stuck open never reached the stall handler"
    finally:
        release.set()
        worker.join(10)


def test_an_open_that_returns_does_not_fire_the_handler_later(stall_handlers):
    s, token = session_mod.open_session(loopback_settings(None), "r1", ("robot", 0))
    try:
        assert token is not None
        # The open's watchdog, if its thread is still there: a cancelled one ends at once,
        # one left running fires after OPEN_STALL_S; either way it is over after the join.
        for t in threading.enumerate():
            if isinstance(t, threading.Timer) and t.function is session_mod._stalled:
                t.join(5)
        assert not stall_handlers.is_set(), "the watchdog outlived a finished open"
    finally:
        session_mod.release([token], s)


def _stall_in_child(argv: list[str], restarts: int) -> subprocess.CompletedProcess:
    """A process with a live listening session whose open is declared stuck."""
    port = free_tcp_port()
    code = textwrap.dedent(f"""
        import os, sys, zenoh
        from rtt.restart import restart_when_stuck
        from transport import session
        from transport.config import loopback_settings
        sys.argv = ["rtt", *{argv!r}]
        s = zenoh.open(loopback_settings({port}).to_zenoh_config())  # zenoh's threads run
        restart_when_stuck("test")
        session._stalled("r1", ("robot", 0))
        print("not restarted")
    """)
    env = dict(ENV, RTT_STALL_RESTARTS=str(restarts))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env=env)


def test_a_stuck_process_becomes_its_own_command_again():
    proc = _stall_in_child(["--version"], restarts=0)
    assert "restarting the process" in proc.stderr
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"rtt {rtt.version()}"  # the exec'd `rtt --version`
    assert "not restarted" not in proc.stdout


def test_a_process_stuck_every_time_gives_up_with_exit_1():
    from rtt.restart import MAX_RESTARTS

    proc = _stall_in_child(["--version"], restarts=MAX_RESTARTS)
    assert proc.returncode == 1
    assert "giving up" in proc.stderr and "rtt " not in proc.stdout
