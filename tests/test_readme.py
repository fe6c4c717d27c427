"""Every command line of the README's "Using it" block runs as written, so the README cannot
drift from the command line. Only what would make a test slow is shrunk, each by a rule
below that names the line it applies to: step, seed and run counts, the 16-robot team
(its planner takes ~45 s to compile on an empty cache), and the one-machine team file's
ports (free ones). The lines run in order, in a scratch directory, as a user would type
them from the repository's root (so `runs/s3` is there for `rtt view` when it comes)."""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

from runtime_util import ENV, two_host_ports

ROOT = Path(__file__).resolve().parents[1]

# (a fragment of the README line, the arguments to add or replace): the only changes.
SHRINK = [
    ("run sensing --clock wall --fault kill:leader@5", {"--steps": "60"}),  # the kill at 5 s
    ("rtt run ", {"--steps": "5"}),
    ("scenarios make --robots 16", {"--robots": "3", "--targets": "3"}),
    ("plan-bench --all", {"--solves": "2", "--no-compile": None}),
    ("rtt bench ", {"--seeds": "1", "--steps": "5"}),
    ("rtt chaos ", {"--lockstep": "1", "--wall": "0"}),
]
# Lines whose exit status is not 0, and why.
EXIT = {"launch deploy/team.yaml --host laptop-a": 2}  # this machine is not laptop-a


def readme_lines() -> list[str]:
    block = (ROOT / "README.md").read_text().split("## Using it", 1)[1].split("```")[1]
    return [re.split(r"\s#\s", line)[0].strip() for line in block.splitlines()
            if line.strip().startswith(".venv/bin/rtt")]


def shrunk(line: str) -> tuple[list[str], str | None]:
    """(argv, file its stdout goes to) for a README line."""
    words, out = shlex.split(line), None
    if ">" in words:
        words, out = words[:words.index(">")], words[words.index(">") + 1]
    args = words[1:]
    for fragment, change in SHRINK:
        if fragment in line:
            for flag, value in change.items():
                if flag in args:
                    i = args.index(flag)
                    del args[i:i + (1 if value is None else 2)]
                args += [flag] if value is None else [flag, value]
            break
    return [sys.executable, "-m", "rtt.cli", *args], out


def one_machine_team(tmp: Path) -> None:
    """deploy/ in the scratch directory: team.yaml as shipped, team-local.yaml on free
    ports and 20 steps."""
    (tmp / "deploy").mkdir()
    shutil.copy(ROOT / "deploy" / "team.yaml", tmp / "deploy" / "team.yaml")
    data = yaml.safe_load((ROOT / "deploy" / "team-local.yaml").read_text())
    data["hosts"]["laptop-a"]["port"], data["hosts"]["laptop-b"]["port"] = two_host_ports()
    data["steps"] = 20
    (tmp / "deploy" / "team-local.yaml").write_text(yaml.safe_dump(data, sort_keys=False))


def _closes(port: int, within: float = 10.0) -> bool:
    """Whether nothing answers on `port` any more, within `within` s (a killed server's
    socket goes with its process, a moment after the kill: no event to await)."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
        except OSError:
            return True
        time.sleep(0.1)
    return False


def test_every_readme_command_line_runs_as_written(tmp_path):
    lines = readme_lines()
    assert len(lines) >= 15, lines  # the block was found
    one_machine_team(tmp_path)
    pending: dict[str, subprocess.Popen] = {}  # a team's first host, until its second runs
    for line in lines:
        argv, stdout_to = shrunk(line)
        if "view " in line:  # serves until stopped: it must print where
            proc = subprocess.Popen(argv, cwd=tmp_path, env=ENV, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    start_new_session=True)  # the viewer's server with it
            stop = lambda: os.killpg(proc.pid, signal.SIGTERM)  # noqa: E731
            watchdog = threading.Timer(60, stop)  # never waits for good
            watchdog.start()
            try:
                said = [proc.stdout.readline()]
                while "serving" not in said[-1] and said[-1] and len(said) < 50:
                    said.append(proc.stdout.readline())
                assert "at http://127.0.0.1:" in said[-1], (line, said)
            finally:
                watchdog.cancel()
                stop()
                proc.wait(30)
            # stopped, it leaves no server behind (one used to keep serving, orphaned)
            port = int(said[-1].split("at http://127.0.0.1:")[1].split("/")[0].split("?")[0])
            assert _closes(port), (line, port)
            continue
        if "team-local.yaml --host laptop-a" in line:  # waits for laptop-b: start it first
            pending["laptop-a"] = subprocess.Popen(argv, cwd=tmp_path, env=ENV, text=True,
                                                   stdout=subprocess.PIPE,
                                                   stderr=subprocess.PIPE)
            continue
        proc = subprocess.run(argv, cwd=tmp_path, env=ENV, text=True, capture_output=True,
                              timeout=600)
        want = next((code for fragment, code in EXIT.items() if fragment in line), 0)
        assert proc.returncode == want, (line, proc.stdout[-2000:], proc.stderr[-2000:])
        if stdout_to:
            (tmp_path / stdout_to).write_text(proc.stdout)
        if "team-local.yaml --host laptop-b" in line:
            first = pending.pop("laptop-a")
            _, err = first.communicate(timeout=120)
            assert first.returncode == 0, ("laptop-a", err[-2000:])
    assert not pending
    assert (tmp_path / "runs" / "s3" / "metrics.json").is_file()
