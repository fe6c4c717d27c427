"""Builds the planner's NLP solver once per shape, optionally from C compiled and cached on disk.

Compiling is optional: with no C compiler, or when compiling fails, the solver runs the
same functions in CasADi's virtual machine (logged once). JIT is not used because it
recompiles in every process; the cache key covers everything the generated code depends on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import io
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca

from tracking.planner_model import CSTAR_P, Layout, PlanShape, build_problem
from tracking.sensor import Channel, SensorModel

log = logging.getLogger(__name__)

# Bump when the generated problem changes in a way the key does not see.
MODEL_VERSION = "1"
_warned_no_compile = False
# Solvers built in this process (tests check that a planner never rebuilds).
BUILD_COUNT = 0


@dataclass
class SolverBundle:
    solver: ca.Function
    traces: ca.Function
    layout: Layout
    compiled: bool


def solver_kind() -> str:
    return os.environ.get("RTT_PLANNER_SOLVER", DEFAULT_KIND)


# SQP whose QPs qpOASES solves (dense). It was qrqp, whose active set cycles on this
# problem: at 8×8 a stretch of ~15 steps hit its iteration cap in every QP (12 ms each),
# whole solves took 250–390 ms, most ended as fallbacks, and in wall clock the
# coordinator fell three steps behind and was taken over. qpOASES solved the same run's
# QPs with no fallback (8×8 memory run: max 24 ms against 391 ms a solve) and tracks as
# well on the shipped scenarios (docs/runtime.md, "Where the time goes").
DEFAULT_KIND = "sqp-qpoases"

# Active-set iterations of one qrqp QP (its default is 1000), for RTT_PLANNER_SOLVER=
# sqp-qrqp: past a few dozen a QP was cycling (single SQP steps of 400 ms at 8×8).
QP_MAX_ITER = 50


@contextlib.contextmanager
def quiet_native_stdout():
    """qpOASES prints its licence banner whenever a solver (and each of its memories) is
    made, and `rtt run` and `rtt plan-build` print results on stdout. CasADi's Python
    module sends its C++ output to Python's sys.stdout, so that is where it is caught
    (measured: silencing file descriptor 1 as well changed nothing, piped or not)."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def _options(kind: str, max_iter: int) -> tuple[str, dict]:
    parts = kind.split("-")
    if parts[0] == "sqp":
        qp = parts[1] if len(parts) > 1 else "qpoases"
        convex = parts[2] if len(parts) > 2 else "eigen"
        qp_opts = {"qrqp": {"print_iter": False, "print_header": False, "print_info": False,
                            "error_on_fail": False,
                            "max_iter": QP_MAX_ITER},
                   "qpoases": {"printLevel": "none", "sparse": False, "error_on_fail": False},
                   "daqp": {"error_on_fail": False}}.get(qp, {})
        opts = {
            "qpsol": qp, "qpsol_options": qp_opts, "max_iter": max_iter,
            "print_header": False, "print_iteration": False, "print_status": False,
            "print_time": False, "error_on_fail": False,
            "tol_pr": float(os.environ.get("RTT_TOL_PR", 1e-8)),
            "tol_du": float(os.environ.get("RTT_TOL_DU", 1e-6)),
            "min_step_size": 1e-12,
            "max_iter_ls": 3,
        }
        if convex == "eigen":
            opts.update(convexify_strategy="eigen-clip", max_iter_eig=1000,
                        convexify_margin=float(os.environ.get("RTT_CMARGIN", 1e-3)))
        return "sqpmethod", opts
    return "ipopt", {
        "print_time": False, "error_on_fail": False,
        "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": 1e-8,
                  "warm_start_init_point": "yes", "mu_init": 1e-4,
                  "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
                  "mu_strategy": "monotone"},
    }


def _hessian_for(kind: str, prob) -> ca.Function:
    if kind.startswith("sqp"):
        return prob.hess_lag
    # IPOPT takes the upper triangle only
    lay = prob.layout
    x, p = ca.MX.sym("x", lay.n_x), ca.MX.sym("p", lay.n_p)
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", lay.n_g)
    return ca.Function("nlp_hess_l", [x, p, lf, lg], [ca.triu(prob.hess_lag(x, p, lf, lg))],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


def cache_root(cache_dir: str | None) -> Path:
    if cache_dir:
        return Path(cache_dir)
    env = os.environ.get("RTT_CACHE_DIR")
    if env:
        return Path(env) / "planner"
    return Path.home() / ".cache" / "rtt" / "planner"


def _source_digest() -> str:
    """The generated code follows from these sources: any edit invalidates the cache.

    (This file's own option and policy code does not reach the generated C; bump
    MODEL_VERSION if `_hessian_for` changes.)
    """
    import tracking.planner_model as model
    import tracking.sensor as sensor_mod
    import tracking.zones as zones_mod

    h = hashlib.sha256()
    for mod in (model, sensor_mod, zones_mod):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()


def cache_key(shape: PlanShape, dt: float, sensor: SensorModel, kind: str) -> str:
    # Only the NLP's family reaches the generated C (`_hessian_for`): the QP solver and
    # sqpmethod's options are chosen when the library is loaded, so changing them
    # recompiles nothing.
    family = kind.split("-")[0]
    text = repr((MODEL_VERSION, shape, float(dt), sensor, family, CSTAR_P, ca.__version__,
                 _source_digest()))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


# Above this many robot–target pairs gcc takes minutes (~6 min at 32×32), so by default a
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
    if compiled is True or shape.robots * shape.targets <= INLINE_COMPILE_MAX_PAIRS:
        return "inline"
    return "background"


def build_solver(shape: PlanShape, dt: float, sensor: SensorModel, *,
                 compiled: bool | None = None, cache_dir: str | None = None,
                 max_iter: int = 50) -> SolverBundle:
    """The solver of one shape. A compiled library in the cache is loaded as it is (no
    symbolic build: that took ~2 s per process at 16×16, 16 processes at once); otherwise
    the problem is built and, by `compile_mode`, compiled first or run in CasADi's VM."""
    global BUILD_COUNT
    BUILD_COUNT += 1
    kind = solver_kind()
    name, opts = _options(kind, max_iter)
    mode = compile_mode(compiled, shape)
    if mode != "off":
        libs = _cached_libs(shape, dt, sensor, kind, cache_dir)
        if libs is not None:
            bundle = _load(libs, name, opts, Layout(shape))
            if bundle is not None:
                return bundle
    prob, hess, nlp = _problem(shape, dt, sensor, kind)
    libs = None
    if mode == "inline":
        libs = _compiled_libs(shape, dt, sensor, kind, name, opts, nlp, hess, prob,
                              cache_dir)
    elif mode == "background":
        _spawn_background_compile(shape, dt, sensor, cache_dir)
    if libs is not None:
        bundle = _load(libs, name, opts, prob.layout)
        if bundle is not None:
            return bundle
    solver = ca.nlpsol("plan", name, nlp, dict(opts, hess_lag=hess))
    return SolverBundle(solver, prob.traces, prob.layout, False)


def _problem(shape: PlanShape, dt: float, sensor: SensorModel, kind: str):
    """The symbolic problem, its Hessian for `kind`, and the NLP dict CasADi takes."""
    prob = build_problem(shape, dt, sensor)
    return prob, _hessian_for(kind, prob), {"x": prob.x, "p": prob.p, "f": prob.f, "g": prob.g}


def _load(libs: tuple[Path, Path], name: str, opts: dict, layout: Layout) -> SolverBundle | None:
    nlp_so, hess_so = libs
    try:
        solver = ca.nlpsol("plan", name, str(nlp_so),
                           dict(opts, hess_lag=ca.external("nlp_hess_l", str(hess_so))))
        traces = ca.external("traces", str(hess_so))
        return SolverBundle(solver, traces, layout, True)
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
    subprocess.Popen([sys.executable, "-m", "tracking.planner_build", spec], env=env,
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
    name, opts = _options(kind, max_iter)
    prob, hess, nlp = _problem(shape, dt, sensor, kind)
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
            with _Ticker(progress, f"compiling planner {shape.robots}x{shape.targets} "
                         f"(zones {shape.sensing_slots}+{shape.comm_slots}) into {root}"):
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
    """Background compile: `python -m tracking.planner_build SPEC` fills the cache."""
    spec = json.loads(spec_json)
    shape = PlanShape(*spec["shape"])
    sensor = SensorModel(Channel(**spec["sensor"]["range"]), Channel(**spec["sensor"]["bearing"]))
    return 0 if ensure_compiled(shape, spec["dt"], sensor, cache_dir=spec["cache_dir"],
                                max_iter=1) else 1


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1]))
