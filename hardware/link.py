"""Connecting one Crazyflie through cflib, with a deadline.

cflib's `SyncCrazyflie` waits on its connection event without a timeout, so a peer that never
answers (out of range, switched off, a wrong address) blocks it forever. Here the link is
opened with the asynchronous API and waited on with a deadline; failures are retried until
the deadline. The cflib callbacks run on the link's one thread and only enqueue.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Callable

log = logging.getLogger("rtt.hw.link")

LOG_VARS = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "pm.vbat")
LOG_PERIOD_MS = 20
RETRY_S = 0.3

_drivers_lock = threading.Lock()
_drivers_ready = False


def init_drivers() -> None:
    """cflib's link drivers, once per process (it appends to a module-level list)."""
    global _drivers_ready
    with _drivers_lock:
        if not _drivers_ready:
            import cflib.crtp

            cflib.crtp.init_drivers()
            _drivers_ready = True


def raise_priority(niceness: int = -10) -> bool:
    """Ask the OS to schedule this process first: a setpoint stream that the machine's other
    work delays by 0.5 s makes the firmware level the drone, 2 s cuts its motors. Needs
    CAP_SYS_NICE (or root); without it the process runs at its normal priority."""
    import os

    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
        return True
    except (OSError, AttributeError):
        return False


def default_factory(cache_dir: str | None) -> Callable[[], object]:
    def make():
        from cflib.crazyflie import Crazyflie

        # The TOC cache: a drone whose TOC CRC is known skips the TOC download.
        return Crazyflie(rw_cache=cache_dir) if cache_dir else Crazyflie()
    return make


class ConnectFailed(Exception):
    pass


def close_quietly(cf, timeout: float = 3.0) -> None:
    """`close_link` can wait on the link's threads; never let it hold the caller long."""
    t = threading.Thread(target=_close, args=(cf,), daemon=True, name="cf-close")
    t.start()
    t.join(timeout)


def _close(cf) -> None:
    try:
        cf.close_link()
    except Exception as exc:
        log.debug("close_link: %s", exc)


def connect(uri: str, robot: int, sink: queue.Queue, timeout: float,
            factory: Callable[[], object], stop: threading.Event | None = None):
    """A fully connected Crazyflie with its telemetry log block started, or ConnectFailed.

    Telemetry arrives on `sink` as ("log", robot, monotonic time, {var: value}); a link
    that drops later as ("lost", robot, message)."""
    from cflib.crazyflie.log import LogConfig

    stop = stop or threading.Event()
    deadline = time.monotonic() + timeout
    last = "no attempt"
    while not stop.is_set():
        left = deadline - time.monotonic()
        if left <= 0:
            break
        answer: queue.Queue = queue.Queue()
        cf = None
        try:
            cf = factory()
            cf.fully_connected.add_callback(lambda _uri: answer.put(("ok", "")))
            cf.connection_failed.add_callback(lambda _uri, msg: answer.put(("fail", str(msg))))
            cf.open_link(uri)
            kind, msg = answer.get(timeout=left)
        except queue.Empty:
            kind, msg = "timeout", f"no answer within {timeout:.1f} s"
        except Exception as exc:  # a radio that is missing or claimed by another process
            kind, msg = "fail", f"{type(exc).__name__}: {exc}"
        if kind == "ok" and not stop.is_set():
            try:
                conf = LogConfig(name="rtt", period_in_ms=LOG_PERIOD_MS)
                for var in LOG_VARS:
                    conf.add_variable(var, "float")
                cf.log.add_config(conf)
                conf.data_received_cb.add_callback(
                    lambda _ts, data, _conf: sink.put(("log", robot, time.monotonic(), data)))
                conf.error_cb.add_callback(
                    lambda _conf, msg: sink.put(("lost", robot, f"log block: {msg}")))
                cf.connection_lost.add_callback(
                    lambda _uri, msg: sink.put(("lost", robot, str(msg))))
                conf.start()
                return cf
            except Exception as exc:
                kind, msg = "fail", f"telemetry set-up: {type(exc).__name__}: {exc}"
        last = msg
        log.info("robot %d: %s: %s", robot, uri, msg)
        if cf is not None:
            close_quietly(cf)
        if kind == "timeout":
            break
        stop.wait(min(RETRY_S, max(0.0, deadline - time.monotonic())))
    raise ConnectFailed(f"{uri}: {last}")
