"""One Zenoh session's lifecycle, shared by every wrapper around a session (the team's Bus,
the hardware channel): open with its liveliness token, wait for a remote subscriber, and
close everything declared on it even when something fails half-way."""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable, Iterable

import zenoh

from . import keys
from .config import SessionSettings
from .membership import declare_alive

log = logging.getLogger("transport.session")

_log_once = threading.Lock()
_log_ready = False


def init_zenoh_logging(level: str = "error") -> None:
    """zenoh's Rust log, from RUST_LOG if set, else `level`; once per process."""
    global _log_ready
    with _log_once:
        if not _log_ready:
            try:
                zenoh.init_log_from_env_or(level)
            except Exception:  # already initialised by someone else
                pass
            _log_ready = True


# How long a process asks the network whether its identity is taken. The answer comes as
# soon as every route has replied (well under a millisecond on loopback); this is the bound.
ALIVE_QUERY_S = 1.0

# An open that has not returned after this long is stuck, not slow (it takes well under a
# second, also with 17 processes starting on 2 cores): zenoh 1.10.2 can deadlock a
# session's routing tables while a starting team's links churn (eclipse-zenoh/zenoh#2581;
# seen here as a robot hung for minutes in its first liveliness query, about once in ten
# secured router-topology starts). Nothing inside the process can undo that.
OPEN_STALL_S = 20.0
_open_stalled: list[Callable[[], None]] = []


def on_open_stall(handler: Callable[[], None]) -> None:
    """Call `handler` (on a timer thread) when an `open_session` of this process has not
    returned after OPEN_STALL_S. A process entry point installs one that restarts the
    process (rtt.restart); library users get the warning alone."""
    _open_stalled.append(handler)


def _stalled(run: str, alive) -> None:
    who = " ".join(map(str, alive)) if alive else "this process"
    log.warning("the zenoh session of %s in run %s has not opened after %.0f s", who, run,
                OPEN_STALL_S)
    for handler in list(_open_stalled):
        handler()


class AlreadyRunning(RuntimeError):
    """Another live process of the run holds this identity's liveliness token: a second
    `rtt agent --id 0` would have had the team drop the real robot 0's traffic."""

    def __init__(self, run: str, role: str, ident):
        super().__init__(f"{role} {ident} is already running in run {run} (a live process "
                         "holds its liveliness token); refusing a second process with that id")
        self.role, self.ident = role, ident


def open_session(settings: SessionSettings, run: str,
                 alive: tuple[str, Any] | None) -> tuple[zenoh.Session, Any]:
    """The session and its liveliness token (None without `alive`); closed again if the
    token cannot be declared. Raises `AlreadyRunning` when a process this session can
    reach holds the token already. (Two processes started at the same instant can both
    miss each other; the check is for a process started into a running team.)"""
    init_zenoh_logging()
    watchdog = threading.Timer(OPEN_STALL_S, _stalled, (run, alive))
    watchdog.daemon = True
    watchdog.start()
    try:
        session = zenoh.open(settings.to_zenoh_config())
        try:
            token = None
            if alive is not None:
                key = keys.alive(run, *alive)
                replies = session.liveliness().get(key, timeout=ALIVE_QUERY_S)
                if any(r.ok is not None for r in replies):
                    raise AlreadyRunning(run, *alive)
                token = declare_alive(session, run, *alive)
        except BaseException:
            session.close()
            raise
    finally:
        watchdog.cancel()
    return session, token


def release(items: Iterable[Any], session: zenoh.Session | None) -> None:
    """Undeclare (or close) every item, then close the session; one failure never stops
    the rest."""
    for item in items:
        if item is None:
            continue
        try:
            (item.undeclare if hasattr(item, "undeclare") else item.close)()
        except Exception as exc:  # keep closing the rest
            log.debug("undeclare failed: %s", exc)
    if session is not None:
        session.close()


def wait_remote_subscriber(session: zenoh.Session, key: str, timeout: float) -> bool:
    """Until a subscriber in another session matches `key` (a start-up barrier, so a first
    message is not published into the void). The probe only counts remote destinations:
    this session's own subscriptions would otherwise make it match before any link is up."""
    probe = session.declare_publisher(str(key), allowed_destination=zenoh.Locality.REMOTE)
    seen = threading.Event()
    listener = probe.declare_matching_listener(
        lambda status: seen.set() if status.matching else None)
    try:
        return probe.matching_status.matching or seen.wait(timeout)
    finally:
        listener.undeclare()
        probe.undeclare()


class SessionHolder:
    """One zenoh session, its liveliness token and what was declared on it, with
    `open`/`close` and `with`: the lifecycle the team's `Bus` and the gateway's `HwChannel`
    share. `close` undeclares everything, then closes the session; safe to call twice."""

    _name = "session"  # for the error of a use before `open`

    def __init__(self, settings: SessionSettings, run: str, alive: tuple[str, Any] | None):
        self.settings = settings
        self.run = run
        self._alive = alive
        self._session: zenoh.Session | None = None
        self._token = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list = []

    def open(self):
        self._session, self._token = open_session(self.settings, self.run, self._alive)
        return self

    def _forget(self) -> list:
        """Everything declared, now out of this object's hands (for `close` to release)."""
        items = [self._token, *self._subscribers, *self._publishers.values()]
        self._token, self._subscribers, self._publishers = None, [], {}
        return items

    def close(self) -> None:
        items = self._forget()
        session, self._session = self._session, None
        release(items, session)

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def links(self) -> str:
        """This session's zenoh id and the ids it has a link to: what a start-up stuck
        waiting for a teammate says, to tell a missing link from a missing process."""
        info = self.session.info
        return (f"zid {info.zid()}, linked to peers {sorted(map(str, info.peers_zid()))} "
                f"and routers {sorted(map(str, info.routers_zid()))}")

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError(f"{self._name} is not open")
        return self._session
