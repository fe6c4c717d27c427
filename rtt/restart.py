"""Restart this process in place when its Zenoh session is stuck opening.

Why in place: the process keeps its pid, its log and its parent, so the launcher (or the
zygote that forked it) supervises it as before and the team sees a late joiner, not a
failure. `execv` ends every thread, the deadlocked zenoh ones too, and the kernel closes
its sockets (Rust opens them close-on-exec), so the peers drop the stuck links.
"""

from __future__ import annotations

import logging
import os
import sys

from transport.session import OPEN_STALL_S, on_open_stall

RESTARTS_ENV = "RTT_STALL_RESTARTS"  # how often this process has restarted, across execs
MAX_RESTARTS = 3


def restart_when_stuck(what: str) -> None:
    """From now on, a stuck session open restarts this process (at most MAX_RESTARTS
    times, then it exits 1, which its launcher reports as a failed start-up)."""
    on_open_stall(lambda: _restart(what))


def _restart(what: str) -> None:
    done = int(os.environ.get(RESTARTS_ENV, "0") or 0)
    if done >= MAX_RESTARTS:
        print(f"rtt {what}: its Zenoh session did not open in {OPEN_STALL_S:.0f} s, "
              f"{done + 1} times; giving up", file=sys.stderr, flush=True)
        os._exit(1)
    print(f"rtt {what}: its Zenoh session did not open in {OPEN_STALL_S:.0f} s "
          "(zenoh#2581's deadlock); restarting the process", file=sys.stderr, flush=True)
    os.environ[RESTARTS_ENV] = str(done + 1)
    logging.shutdown()
    sys.stdout.flush()
    os.execv(sys.executable, [sys.executable, "-m", "rtt.cli", *sys.argv[1:]])
