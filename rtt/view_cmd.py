"""`rtt view DIR | FILE.rrd`: replay a run's recording in the Rerun viewer."""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote

WEB_READY_S = 30.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="replay a run's Rerun recording",
                       description="Open DIR/run.rrd (or FILE.rrd) in the Rerun viewer. "
                       "Without a display use --web: it serves the web viewer on loopback "
                       "and prints its URL.")
    p.add_argument("path", help="a run directory (holding run.rrd) or an .rrd file")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer on 127.0.0.1 instead of opening a window")
    p.add_argument("--port", type=int, default=0,
                   help="--web: HTTP port of the web viewer (default: a free one)")
    p.add_argument("--grpc-port", type=int, default=0,
                   help="--web: port of the gRPC server the page reads from (default: a free one)")
    p.set_defaults(func=run)


def resolve(path: str) -> Path:
    p = Path(path)
    if p.is_dir():
        return p / "run.rrd"
    return p


def has_display() -> bool:
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def web_url(http_port: int, grpc_port: int) -> str:
    proxy = quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    return f"http://127.0.0.1:{http_port}/?url={proxy}"


def serve_web(rrd: Path, http_port: int = 0, grpc_port: int = 0, **popen) -> tuple[subprocess.Popen, str]:
    """Start `rerun FILE --serve-web` on loopback; return once the page answers."""
    http_port = http_port or free_port()
    grpc_port = grpc_port or free_port()
    # `python -m rerun` runs the viewer binary as its own child: give them a process group
    # so `stop` ends both, not just the wrapper (which left servers orphaned).
    proc = subprocess.Popen([sys.executable, "-m", "rerun", str(rrd), "--serve-web",
                             "--bind", "127.0.0.1", "--web-viewer-port", str(http_port),
                             "--port", str(grpc_port)], stdin=subprocess.DEVNULL,
                            start_new_session=True, **popen)
    deadline = time.monotonic() + WEB_READY_S
    try:
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"rerun --serve-web exited with {proc.returncode}")
            try:
                with socket.create_connection(("127.0.0.1", http_port), timeout=0.5):
                    return proc, web_url(http_port, grpc_port)
            except OSError:
                time.sleep(0.1)  # a port has no event to await
    except BaseException:  # Ctrl-C or SIGTERM while it starts: no server left behind
        stop(proc)
        raise
    stop(proc)
    raise RuntimeError(f"the web viewer did not come up on port {http_port}")


def stop(proc: subprocess.Popen, grace: float = 5.0) -> None:
    """End a viewer started by `serve_web` and everything it started."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(grace)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass
    try:  # the binary may outlive the wrapper for a moment
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def run(args: argparse.Namespace) -> int:
    rrd = resolve(args.path)
    if not rrd.is_file():
        spool = rrd.parent / ".rerun-spool"
        hint = (f" (per-process files in {spool}: a run that did not finish; merge them with "
                f"`python -m rerun rrd merge {spool}/*.rrd -o {rrd}`)" if spool.is_dir() else "")
        print(f"rtt view: no recording at {rrd}{hint}", file=sys.stderr)
        return 2
    if args.web:
        # The server has its own process group (see serve_web), so a SIGTERM to this one
        # (`kill`, a service manager, a test) left it serving, orphaned: stop it first. Set
        # before the server starts: set after the URL was printed, a SIGTERM sent on
        # reading the URL could come first (the README test caught that race).
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
        try:
            proc, url = serve_web(rrd, args.port, args.grpc_port,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except RuntimeError as exc:
            print(f"rtt view: {exc}", file=sys.stderr)
            return 1
        try:
            print(f"rtt view: serving {rrd} at {url}  (Ctrl-C to stop)", flush=True)
            return proc.wait()
        except KeyboardInterrupt:
            return 0
        finally:
            stop(proc)
    if not has_display():
        print("rtt view: no display (DISPLAY and WAYLAND_DISPLAY are unset); use "
              f"`rtt view {args.path} --web` to serve the web viewer on loopback",
              file=sys.stderr)
        return 2
    try:
        return subprocess.call([sys.executable, "-m", "rerun", str(rrd)])
    except KeyboardInterrupt:
        return 0
