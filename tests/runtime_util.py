"""Running `rtt run` as a real command from tests."""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import zenoh

from transport import keys
from transport.config import free_tcp_port, free_tcp_ports, loopback_settings

ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1")


def rtt(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rtt.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=ENV)


def rtt_run(scenario: str, out: Path, *args: str, timeout: float = 600) -> dict:
    proc = rtt("run", scenario, "--out", str(out), "--quiet", *args, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr + logs(out)
    return json.loads((out / "metrics.json").read_text())


def logs(out: Path) -> str:
    d = Path(out) / "logs"
    if not d.is_dir():
        return ""
    return "".join(f"\n--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(d.glob("*.log")))


def holders(path: str) -> list[int]:
    """Pids that have `path` open (of those this user may look at): e.g. who holds the CPU
    latency request (`rtt.cpu_latency`)."""
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{pid}/fd/{fd}") == path:
                    out.append(int(pid))
                    break
            except OSError:
                continue
    return out


def wait_for_pids(out: Path, proc: subprocess.Popen, timeout: float = 60.0) -> dict:
    """pids.json of the launcher `proc` writing into `out`, once it has started the team
    (the launcher must still be running). A file's creation has no event to await."""
    pids = out / "pids.json"
    deadline = time.monotonic() + timeout
    while not pids.exists():
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else "launcher ended"
        assert time.monotonic() < deadline, f"no {pids} after {timeout:.0f} s"
        time.sleep(0.02)
    return json.loads(pids.read_text())


def free_port_pair() -> int:
    """A port p such that p and p + 1 are both free just now (a team-file host listens on
    consecutive ports)."""
    while True:
        (p,) = free_tcp_ports(1)
        try:
            with socket.socket() as s:
                s.bind(("127.0.0.1", p + 1))
            return p
        except OSError:
            continue


def two_host_ports() -> tuple[int, int]:
    """Free ports for deploy/team-local.yaml's two hosts: laptop-a listens on a and a + 1
    (world, robot 0), laptop-b on b."""
    a, b = free_port_pair(), free_tcp_ports(1)[0]
    while b in (a, a + 1):
        b = free_tcp_ports(1)[0]
    return a, b


class Hostile:
    """A zenoh peer the run connects to (`--zenoh-connect`): it hears every message of the
    run and may send any bytes on any key."""

    def __init__(self, out: Path, *run_args: str):
        self.port = free_tcp_port()
        self.out = out
        self.args = run_args

    def __enter__(self) -> "Hostile":
        self.session = zenoh.open(loopback_settings(self.port).to_zenoh_config())
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "rtt.cli", "run", *self.args, "--out", str(self.out),
                 "--quiet", "--zenoh-connect", f"tcp/127.0.0.1:{self.port}"], env=ENV,
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            self.run = wait_for_pids(self.out, self.proc, 120.0)["run"]
            self.q: queue.Queue = queue.Queue()
            self.sub = self.session.declare_subscriber(
                f"{keys.prefix(self.run)}/**",
                lambda s: self.q.put((str(s.key_expr), bytes(s.payload))))
        except BaseException:
            if getattr(self, "proc", None) is not None and self.proc.poll() is None:
                self.proc.kill()
            self.session.close()
            raise
        return self

    def wait_for(self, pred, timeout: float = 120.0) -> tuple[str, dict]:
        """The first message heard (key, decoded map) for which `pred(key, map)` holds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                key, payload = self.q.get(timeout=0.5)
            except queue.Empty:
                assert self.proc.poll() is None, "the run ended first"
                continue
            d = msgpack.unpackb(payload, strict_map_key=False)
            if pred(key, d):
                return key, d
        raise AssertionError("never heard it")

    def put(self, key: str, d: dict) -> None:
        self.session.put(key, msgpack.packb(d, use_bin_type=True))

    def finish(self, timeout: float = 120.0) -> subprocess.CompletedProcess:
        try:
            stdout, stderr = self.proc.communicate(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        return subprocess.CompletedProcess(self.proc.args, self.proc.returncode, stdout, stderr)

    def __exit__(self, *exc) -> None:
        try:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(30)
            self.sub.undeclare()
        finally:
            self.session.close()


def ctrl_c_as_in_a_terminal() -> None:
    """A Popen `preexec_fn` for a child a test interrupts with SIGINT: a test runner started
    in the background (`make test &`, nohup) passes SIGINT on ignored, Python then installs
    no KeyboardInterrupt handler, and the interrupted run went on to its end (three Ctrl-C
    tests failed so, only then)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
