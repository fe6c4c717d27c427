"""Compiled planner solvers: each shape's NLP compiled to C once per machine and cached.

`rtt` (its `__init__`) makes `compiled_solver` the source of every planner's solver
(`tracking.planner_solver.use_solver_source`) when it is imported; tracking/ itself only
builds the solver in CasADi's virtual machine. With no C compiler, or when compiling fails,
the planner runs the same functions in the virtual machine (logged once). JIT is not used
because it recompiles in every process; the cache key covers everything the generated code
depends on. One compile per shape per machine: a file lock, and large shapes compile in a
detached background process (`python -m rtt.planner_cache SPEC`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable

import casadi as ca

from tracking.planner_model import CSTAR_P, Layout, PlanShape
from tracking.planner_solver import (DEFAULT_KIND, SolverBundle, clipped_hessian, problem,
                                     quiet_native_stdout, solver_options, vm_bundle)
from tracking.sensor import Channel, SensorModel

log = logging.getLogger(__name__)

# Bump when the generated problem changes in a way the key does not see.
MODEL_VERSION = "1"
_warned_no_compile = False


def solver_kind() -> str:
    """The solver kind (`tracking.planner_solver.solver_options`); RTT_PLANNER_SOLVER picks
    another for an experiment."""
    return os.environ.get("RTT_PLANNER_SOLVER", DEFAULT_KIND)


def cache_root(cache_dir: str | None) -> Path:
    if cache_dir:
        return Path(cache_dir)
    env = os.environ.get("RTT_CACHE_DIR")
    if env:
        return Path(env) / "planner"
    return Path.home() / ".cache" / "rtt" / "planner"


def _source_digest() -> str:
    """The generated code follows from these sources: any edit invalidates the cache.

    (The option and policy code does not reach the generated C; bump MODEL_VERSION if
    `tracking.planner_solver.hessian_for` changes.)
    """
    import tracking.planner_horizon as horizon
    import tracking.planner_model as model
    import tracking.sensor as sensor_mod
    import tracking.zones as zones_mod

    h = hashlib.sha256()
    for mod in (model, horizon, sensor_mod, zones_mod):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()


def cache_key(shape: PlanShape, dt: float, sensor: SensorModel, kind: str) -> str:
    # Only the NLP's family reaches the generated C (`hessian_for`): the QP solver and
    # sqpmethod's options are chosen when the library is loaded, so changing them
    # recompiles nothing.
    family = kind.split("-")[0]
    text = repr((MODEL_VERSION, shape, float(dt), sensor, family, CSTAR_P, ca.__version__,
                 _source_digest()))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


# Above this many robot–target pairs (times the horizon: each stage is one more copy of
# them) gcc takes minutes (~6 min at 32×32), so by default a
# missing library is compiled in a detached background process for later planners, and
# this one runs in the interpreter; below it, compiling inline takes seconds.
INLINE_COMPILE_MAX_PAIRS = 64


def compile_mode(compiled: bool | None, shape: PlanShape) -> str:
    """'inline', 'background' (use cache if present, else compile for next time) or 'off'."""
    if compiled is None:
        env = os.environ.get("RTT_PLANNER_COMPILE")
        if env is not None:
            compiled = env not in ("0", "no", "false", "")
    if compiled is False:
        return "off"
    size = shape.robots * shape.targets * shape.horizon
    if compiled is True or size <= INLINE_COMPILE_MAX_PAIRS:
        return "inline"
    return "background"


def compiled_solver(shape: PlanShape, dt: float, sensor: SensorModel, *, max_iter: int,
                    compiled: bool | None = None, cache_dir: str | None = None) -> SolverBundle:
    """The solver of one shape (a `tracking.planner_solver.SolverSource`). A compiled
    library in the cache is loaded as it is (no symbolic build: that took ~2 s per process
    at 16×16, 16 processes at once); otherwise the problem is built and, by `compile_mode`,
    compiled first or run in CasADi's VM."""
    kind = solver_kind()
    name, opts = solver_options(kind, max_iter, shape.horizon)
    mode = compile_mode(compiled, shape)
    if mode != "off":
        libs = _cached_libs(shape, dt, sensor, kind, cache_dir)
        if libs is not None:
            bundle = _load(libs, kind, name, opts, Layout(shape))
            if bundle is not None:
                return bundle
    prob, hess, nlp = problem(shape, dt, sensor, kind)
    libs = None
    if mode == "inline":
        libs = _compiled_libs(shape, dt, sensor, kind, name, opts, nlp, hess, prob,
                              cache_dir)
    elif mode == "background":
        _spawn_background_compile(shape, dt, sensor, cache_dir)
    if libs is not None:
        bundle = _load(libs, kind, name, opts, prob.layout)
        if bundle is not None:
            return bundle
    return vm_bundle(kind, name, opts, prob, hess, nlp)


def _load(libs: tuple[Path, Path], kind: str, name: str, opts: dict,
          layout: Layout) -> SolverBundle | None:
    nlp_so, hess_so = libs
    try:
        hess = clipped_hessian(ca.external("nlp_hess_l", str(hess_so)), layout, kind)
        solver = ca.nlpsol("plan", name, str(nlp_so), dict(opts, hess_lag=hess))
        traces = ca.external("traces", str(hess_so))
        return SolverBundle(solver, traces, layout, True, hess)
    except RuntimeError as exc:
        _warn_once(f"loading compiled planner failed ({exc}); using the interpreter")
        return None


def _warn_once(msg: str) -> None:
    global _warned_no_compile
    if not _warned_no_compile:
        log.warning(msg)
        _warned_no_compile = True


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc") or shutil.which(
        "clang")


def shape_dir(shape: PlanShape, dt: float, sensor: SensorModel, kind: str | None = None,
              cache_dir: str | None = None) -> Path:
    """The cache directory of one shape's compiled planner."""
    return cache_root(cache_dir) / cache_key(shape, dt, sensor, kind or solver_kind())


def _cached_libs(shape, dt, sensor, kind, cache_dir) -> tuple[Path, Path] | None:
    root = shape_dir(shape, dt, sensor, kind, cache_dir)
    nlp_so, hess_so = root / "nlp.so", root / "hess.so"
    return (nlp_so, hess_so) if nlp_so.exists() and hess_so.exists() else None


@contextlib.contextmanager
def _compile_lock(root: Path, blocking: bool = True):
    """One compile per shape per machine. flock, not a marker file: the kernel releases it
    when its holder dies, so a crashed compile never keeps a shape uncompiled for good.
    Yields False when `blocking` is off and another process holds it."""
    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root / "compile.lock", os.O_CREAT | os.O_RDWR, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def _spawn_background_compile(shape, dt, sensor, cache_dir) -> None:
    """Fills the cache from a detached process (which takes the compile lock itself)."""
    kind = solver_kind()
    root = shape_dir(shape, dt, sensor, kind, cache_dir)
    try:
        with _compile_lock(root, blocking=False) as free:
            if not free:
                return  # another process is compiling it
    except OSError as exc:
        _warn_once(f"cannot use the planner cache ({exc}); the planner runs uncompiled")
        return
    spec = json.dumps({"shape": list(dataclasses.astuple(shape)), "dt": dt,
                       "sensor": dataclasses.asdict(sensor), "cache_dir": cache_dir,
                       "kind": kind})
    env = dict(os.environ, RTT_PLANNER_SOLVER=kind)
    subprocess.Popen([sys.executable, "-m", "rtt.planner_cache", spec], env=env,
                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL, start_new_session=True)
    log.info("planner %s runs uncompiled; compiling it in the background", shape)


def ensure_compiled(shape: PlanShape, dt: float, sensor: SensorModel, *,
                    cache_dir: str | None = None, max_iter: int = 50,
                    progress: Callable[[str], None] | None = None) -> bool:
    """Compile one shape into the cache unless it is there (waiting for another process
    that is compiling it). True when a compiled library is there afterwards."""
    kind = solver_kind()
    if _cached_libs(shape, dt, sensor, kind, cache_dir) is not None:
        return True
    if _compiler() is None:
        _warn_once("no C compiler found; the planner runs uncompiled")
        return False
    name, opts = solver_options(kind, max_iter, shape.horizon)
    prob, hess, nlp = problem(shape, dt, sensor, kind)
    return _compiled_libs(shape, dt, sensor, kind, name, opts, nlp, hess, prob, cache_dir,
                          progress) is not None


def _compiled_libs(shape, dt, sensor, kind, name, opts, nlp, hess, prob, cache_dir,
                   progress=None):
    """Paths of (nlp.so, hess.so) for this problem, compiling them on a cache miss."""
    root = shape_dir(shape, dt, sensor, kind, cache_dir)
    nlp_so, hess_so = root / "nlp.so", root / "hess.so"
    if nlp_so.exists() and hess_so.exists():
        return nlp_so, hess_so
    cc = _compiler()
    if cc is None:
        _warn_once("no C compiler found; the planner runs uncompiled")
        return None
    try:
        with _compile_lock(root):
            if nlp_so.exists() and hess_so.exists():  # compiled while we waited
                return nlp_so, hess_so
            ahead = f", horizon {shape.horizon}" if shape.horizon > 1 else ""
            with _Ticker(progress, f"compiling planner {shape.robots}x{shape.targets} "
                         f"(zones {shape.sensing_slots}+{shape.comm_slots}{ahead}) "
                         f"into {root}"):
                with tempfile.TemporaryDirectory(dir=root) as tmp:
                    with quiet_native_stdout():  # making the solver prints qpOASES' banner
                        _generate(Path(tmp), name, opts, nlp, hess, prob)
                    for stem in ("nlp", "plan_hess"):
                        _compile(cc, Path(tmp) / f"{stem}.c", Path(tmp) / f"{stem}.so")
                    # rename is atomic: a concurrent reader sees nothing or a whole library
                    os.replace(Path(tmp) / "plan_hess.so", hess_so)
                    os.replace(Path(tmp) / "nlp.so", nlp_so)
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        _warn_once(f"compiling the planner failed ({exc}); using the interpreter")
        return None
    return nlp_so, hess_so


class _Ticker:
    """Calls `progress(text + elapsed)` every few seconds while a long step runs."""

    def __init__(self, progress: Callable[[str], None] | None, text: str, every: float = 10.0):
        self.progress, self.text, self.every = progress, text, every
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> "_Ticker":
        if self.progress is not None:
            self.t0 = time.monotonic()
            self.progress(f"{self.text} ...")
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            self.progress(f"{self.text} ... {time.monotonic() - self.t0:.0f} s")

    def __exit__(self, *exc) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self.progress(f"{self.text}: done in {time.monotonic() - self.t0:.0f} s")


def _generate(tmp: Path, name: str, opts: dict, nlp, hess: ca.Function, prob) -> None:
    cwd = os.getcwd()
    os.chdir(tmp)  # generate_dependencies writes into the working directory
    try:
        # with hess_lag given, no exact Hessian is generated (it would dwarf everything else)
        plain = ca.nlpsol("gen", name, nlp, dict(opts, hess_lag=hess))
        plain.generate_dependencies("nlp.c")
        cg = ca.CodeGenerator("plan_hess", {"with_header": False})
        cg.add(hess)
        cg.add(prob.traces)
        cg.generate()
    finally:
        os.chdir(cwd)


def _compile(cc: str, src: Path, out: Path) -> None:
    flags = os.environ.get("RTT_PLANNER_CFLAGS", "-O1").split()
    subprocess.run([cc, *flags, "-fPIC", "-shared", str(src), "-o", str(out)], check=True,
                   capture_output=True, timeout=1800)


def _main(spec_json: str) -> int:
    """Background compile: `python -m rtt.planner_cache SPEC` fills the cache."""
    spec = json.loads(spec_json)
    shape = PlanShape(*spec["shape"])
    sensor = SensorModel(Channel(**spec["sensor"]["range"]), Channel(**spec["sensor"]["bearing"]))
    return 0 if ensure_compiled(shape, spec["dt"], sensor, cache_dir=spec["cache_dir"],
                                max_iter=1) else 1


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1]))
