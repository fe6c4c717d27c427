"""A process that has imported rtt once and forks the run's world and robots from it.

Why: every rtt process imports numpy, CasADi, Zenoh and msgspec, about 0.9 s of CPU. Sixteen
robots and the world paying it at once on a 2-core laptop were 15 s of CPU, most of the
8–11 s from `rtt run` to the first step. A child forked from here starts with all of it
loaded, and its pages are shared until written.

It is started by the launcher before the launcher opens its own Zenoh session, and it opens
none: it holds no threads, so a fork is safe (Rerun is not imported here, since importing
it starts a Tokio runtime; nothing below the world imports Rerun). Protocol, one JSON
object per line:

    launcher → zygote   {"argv": [...], "env": {...}, "log": "/path/robot3.log"}
    zygote → launcher   {"pid": N}                       the child is running
                        {"exit": N, "code": C}           the child ended (C < 0: signal)

The child gets SIGKILL if the zygote dies (PR_SET_PDEATHSIG), and the zygote if the
launcher dies, so no process outlives the run. `ZygoteChild` gives the launcher the part of
`subprocess.Popen` it uses.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading

_PR_SET_PDEATHSIG = 1

# What every child imports anyway; the child's own `rtt.cli.main` finds it loaded.
PRELOAD = ("numpy", "casadi", "zenoh", "msgspec", "yaml", "setproctitle", "agents.agent",
           "sim_backend.world_process", "rtt.cli", "rtt.process_cmds", "tracking.planner",
           "coordinator.group_step")


# Set by the launcher for a child it spawns as a new process: the pid it must not outlive.
DIE_WITH_ENV = "RTT_DIE_WITH"


def die_with_parent(parent: int) -> None:
    """SIGKILL when `parent` dies, including if it died before this call (the signal is
    only armed for a death after it: a zygote killed right after a fork left its child)."""
    import ctypes

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass
    if os.getppid() != parent:
        os._exit(1)


def ignore_interrupts() -> None:
    """A launcher's child: SIGINT is the launcher's to act on, and it stops its children
    with SIGTERM. A terminal's Ctrl-C reaches the whole process group, and the world, hit
    by the SIGINT and then by the launcher's SIGTERM while it wrote its metrics, left a
    run without metrics.json."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _child(request: dict, fds: list[int], zygote: int) -> None:
    """In the forked child: become `rtt <argv>` with its log as stdout and stderr."""
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        die_with_parent(zygote)
        ignore_interrupts()
        null = os.open(os.devnull, os.O_RDONLY)
        log = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(null, 0)  # replaces the zygote's request pipe
        os.dup2(log, 1)  # and its reply pipe
        os.dup2(log, 2)
        for fd in {null, log, *fds} - {0, 1, 2}:
            os.close(fd)
        sys.stdin = open(0, closefd=False)
        sys.stdout = open(1, "w", buffering=1, closefd=False)
        sys.stderr = open(2, "w", buffering=1, closefd=False)
        os.environ.update(request.get("env", {}))
        sys.argv = ["rtt", *request["argv"]]
        from rtt.cli import main

        code = main(request["argv"])
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except KeyboardInterrupt:
        code = 130
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    try:
        import logging

        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


def _title(argv: list[str] | None) -> None:
    """What `ps` and `top` show: the command a child runs, its `--id` first (the title
    cannot be longer than the zygote's own command line), or the zygote's own."""
    try:
        import setproctitle
    except ImportError:
        return
    if argv is None:
        setproctitle.setproctitle("rtt zygote")
        return
    head = argv[:1]
    if "--id" in argv:
        i = argv.index("--id")
        head += argv[i:i + 2]
        argv = argv[:i] + argv[i + 2:]
    setproctitle.setproctitle(" ".join(["rtt", *head, *argv[1:]]))


def serve() -> int:
    """The zygote's loop: fork on each request, report each child's end."""
    launcher = int(os.environ.get("RTT_ZYGOTE_PARENT", os.getppid()))
    die_with_parent(launcher)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher decides when children stop
    import importlib

    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:  # the child imports what it needs itself
            pass
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    out = sys.stdout
    out.write(json.dumps({"ready": True}) + "\n")
    out.flush()
    stdin = sys.stdin.fileno()
    buf = b""
    children: set[int] = set()
    zygote = os.getpid()
    while True:
        ready, _, _ = select.select([stdin, wake_r], [], [])
        if wake_r in ready:
            os.read(wake_r, 4096)
        while children:  # reap every child that ended
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            children.discard(pid)
            code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
            out.write(json.dumps({"exit": pid, "code": code}) + "\n")
            out.flush()
        if stdin in ready:
            chunk = os.read(stdin, 65536)
            if not chunk:  # the launcher is gone or done: so are we (children get SIGKILL)
                return 0
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                request = json.loads(line)
                _title(request["argv"])  # before the fork: the child is named from birth
                pid = os.fork()
                if pid == 0:
                    _child(request, [wake_r, wake_w], zygote)
                _title(None)
                children.add(pid)
                out.write(json.dumps({"pid": pid}) + "\n")
                out.flush()


class Zygote:
    """The launcher's handle on a zygote process."""

    def __init__(self, env: dict[str, str]):
        self.proc = subprocess.Popen([sys.executable, "-m", "rtt.zygote"],
                                     env=dict(env, RTT_ZYGOTE_PARENT=str(os.getpid())),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._lock = threading.Condition()
        self._pids: list[int] = []
        self.exits: dict[int, int] = {}
        first = self.proc.stdout.readline()
        if not first or not json.loads(first).get("ready"):
            raise RuntimeError("the zygote did not start")
        self._reader = threading.Thread(target=self._read, daemon=True, name="zygote-reader")
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            msg = json.loads(line)
            with self._lock:
                if "pid" in msg:
                    self._pids.append(msg["pid"])
                elif "exit" in msg:
                    self.exits[msg["exit"]] = msg["code"]
                self._lock.notify_all()
        with self._lock:  # the zygote ended: so did its children (PDEATHSIG)
            self.gone = True
            self._lock.notify_all()

    gone = False

    def spawn(self, argv: list[str], log_path: str, env: dict[str, str]) -> "ZygoteChild":
        with self._lock:
            n = len(self._pids)
            self.proc.stdin.write((json.dumps({"argv": argv, "env": env, "log": log_path})
                                   + "\n").encode())
            self.proc.stdin.flush()
            if not self._lock.wait_for(lambda: len(self._pids) > n or self.gone, 30.0):
                raise RuntimeError("the zygote did not fork")
            if len(self._pids) <= n:
                raise RuntimeError("the zygote is gone")
            return ZygoteChild(self, self._pids[n])

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class ZygoteChild:
    """What the launcher uses of `subprocess.Popen`, for a child of the zygote."""

    def __init__(self, zygote: Zygote, pid: int):
        self.zygote, self.pid = zygote, pid

    @property
    def returncode(self) -> int | None:
        z = self.zygote
        with z._lock:
            if self.pid in z.exits:
                return z.exits[self.pid]
            return -signal.SIGKILL if z.gone else None

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        z = self.zygote
        with z._lock:
            if not z._lock.wait_for(lambda: self.pid in z.exits or z.gone, timeout):
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)


if __name__ == "__main__":
    sys.exit(serve())
