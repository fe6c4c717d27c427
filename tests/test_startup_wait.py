"""A start-up barrier's clock (agents.runtime.StartupWait): the agent and the world each say
once, not every heartbeat, whom they still wait for."""

from __future__ import annotations

from agents import runtime


def test_a_barrier_warns_once_after_the_bound_and_expires_at_its_deadline(monkeypatch):
    monkeypatch.setattr(runtime, "BARRIER_WARN_S", 3600.0)
    monkeypatch.setattr(runtime, "BARRIER_TIMEOUT_S", 7200.0)
    patient = runtime.StartupWait()
    assert not patient.warn_now() and not patient.expired()
    monkeypatch.setattr(runtime, "BARRIER_WARN_S", -1.0)
    monkeypatch.setattr(runtime, "BARRIER_TIMEOUT_S", -1.0)
    late = runtime.StartupWait()
    assert late.warn_now()
    assert not late.warn_now()  # once
    assert late.expired()
