"""Rerun recording for every rtt process: one recording id, one spool file per process.

API (everything takes plain numbers, numpy arrays, lists, or a `tracking` dataclass):

    launch_env(out_dir, mode="file", connect=None, app_id="rtt") -> dict[str, str]
        The launcher's side: the RTT_RERUN_* variables for every child, with a new
        recording id per call. `RERUN=off` in the launcher's environment forces mode off.
    Recorder.from_env(process, *, zones=None, primary=False, env=None) -> Recorder
        A child's side. `process` names its spool file ("world", "robot0", ...).
        `zones` is `zone_table(scenario)` so `robot_step` can take zone names;
        `primary=True` (the world) also sends the default blueprint (from static_scene,
        framed on the map; at close if static_scene never came) and the run's title.
    rec.static_scene(bounds, zones_truth, title=None)
    rec.world_step(step, t, truth, groups=(), metrics_row=None, *, positions=None,
                   team_means=None, team_covs=None, dead=())
    rec.robot_step(step, t, robot, position, mode, estimate_means=None, estimate_covs=None,
                   solve_ms=0.0, plan_age=0, known_zones=(), is_coordinator=False)
    rec.events(step, t, events, position=None)
    rec.close()
    finish(out_dir, dest=None) -> Path | None        (viz.files; the launcher, after the run)

Environment (set by `launch_env`, read by `Recorder.from_env`):
    RTT_RERUN            off | file | live (default file). `RERUN=off` also means off.
    RTT_RERUN_APP        application id (default "rtt").
    RTT_RERUN_RECORDING  recording id shared by every process of one run.
    RTT_RERUN_DIR        spool directory; each process writes RTT_RERUN_DIR/<process>.rrd.
                         Without it a process records nothing to file (a process started by
                         hand has no run directory to be merged into).
    RTT_RERUN_CONNECT    viewer address for live mode (default rerun+http://127.0.0.1:9876/proxy).

Entity paths, on timelines `step` (sequence) and `sim_time` (seconds). In a run the world
logs them all, each robot's from its report (`robot_step` for every report it records):
robot processes record nothing, since importing Rerun and recording cost each of 16 of them
1.2 s of start-up CPU and ~1.3 ms a step. The column names the call that logs it:
    world                                static, the mirror that puts y up         static_scene
    world/bounds                         static, map outline                       static_scene
    world/zones_truth/<zone>/{fill,outline,label}
                                         static, dimmed, every zone                static_scene
    world/zones_known/robot<c>/<zone>/{fill,outline,label}
                                         a group's known zones, from the step
                                         coordinator c knew them; cleared when c stops
                                         coordinating                              robot_step
    world/targets/target<j>              target truth point                        world_step
    world/trails/targets                 truth trails                              world_step
    world/team_estimate/{means,ellipses} the largest group's estimate, 2σ ellipses world_step
    world/links                          who can reach whom (the radio's groups)   world_step
    world/robots/robot<i>                robot, coloured by mode (grey when dead)  robot_step
                                         (dead: world_step)
    world/trails/robot<i>                its trail, in its colour (viz.palette)    robot_step
    world/estimates/robot<i>/{means,ellipses}  the estimate robot i plans with while it
                                         coordinates or plans alone                robot_step
    world/attacks/robot<i>/{sensing,comm}  red + sensing attacks, blue + comm      events
    plots/{trace,mse,nees,...}           every number in the world's metrics row   world_step
    plots/mode/robot<i>                  mode code (MODE_CODES)                    robot_step
    plots/solve_ms/robot<i>, plots/plan_age/robot<i>, plots/robot_trace/robot<i>   robot_step
    events/<source>                      TextLog of one robot's events, or the world's  events

Mode palette (also the mode codes of plots/mode/*):
    0 nominal green, 1 sensing_attacked orange, 2 jammed blue, 3 escaping (both) purple,
    4 local (planning alone with its link up) yellow, 5 dead grey.

A live viewer is best effort: the spool file is the record. Connecting to an address where
nobody listens blocks Rerun's `set_sinks` for ~5 s and, with the file on the same stream,
loses the file's tail at exit (measured on 0.41), so live data goes through a second stream
that a background thread attaches only once a TCP probe of the viewer succeeds.

Its size (about 770 lines): one `Recorder`, whose entity paths, batching and blueprint
must be read together; the pure parts are `viz.geometry`, `viz.palette` and `viz.files`.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import re
import socket
import threading
import time
import uuid
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from ._lazy import rr

from tracking.events import Event, comm_zone, sensing_zone
from tracking.zones import danger_semi_axes

from . import geometry
from .palette import COMM_RGB, SENSING_RGB, TARGET_RGB, robot_rgb

log = logging.getLogger("rtt.viz")

DEFAULT_APP = "rtt"
DEFAULT_CONNECT = "rerun+http://127.0.0.1:9876/proxy"
SPOOL_DIRNAME = ".rerun-spool"
RERUN_MODES = ("off", "file", "live")  # where a process's recording goes

MODE_CODES = {"nominal": 0, "sensing_attacked": 1, "jammed": 2, "escaping": 3, "local": 4,
              "dead": 5}
MODE_COLORS = {
    "nominal": (46, 204, 113),
    "sensing_attacked": (243, 156, 18),
    "jammed": (52, 152, 219),
    "escaping": (155, 89, 182),
    "local": (241, 196, 15),
    "dead": (127, 140, 141),
}
UNKNOWN_MODE_COLOR = (255, 255, 255)
TEAM_ESTIMATE_COLOR = (255, 105, 180)
ROBOT_ESTIMATE_TINT = 0.55  # opaque tints: alpha renders dark on the light map
LINK_COLOR = (150, 150, 150)

TRAIL_STEPS = 150  # a trail's length; long enough to see a detour round a zone
TRAIL_EVERY = 5  # trails are redrawn every few steps: the tip lags the robot by < 5 steps
MARKS_KEPT = 400  # attack markers per robot and kind
PLUS_SIZE = 0.08
ROBOT_RADIUS = 0.09
TARGET_RADIUS = 0.06
LIVE_PROBE_S = 0.5
LIVE_RETRY_S = 2.0
CLOSE_LIVE_S = 1.0
FLUSH_FILE_S = 10.0
# An entity's batched rows go out after about this many steps, or at most this many
# seconds: a live viewer lags by at most that, a SIGKILLed process loses at most that
# (in a run only the world records, and faults never kill it). Each send_columns costs
# ~0.3 ms of CPU however few rows it has (measured, interleaved with a run's other work),
# and the world sends ~150 entities at 16 robots, so file mode batches more; live mode
# trades CPU for a fresher view.
FLUSH_STEPS = {"file": 30, "live": 5}
FLUSH_S = {"file": 3.0, "live": 0.25}

_warned: set[str] = set()


def _rgba(rgb, a: int) -> tuple[int, int, int, int]:
    return (int(rgb[0]), int(rgb[1]), int(rgb[2]), int(a))


def _guarded(fn):
    """Recording must never take a process down: a failure is logged once per method and
    the run goes on. RTT_RERUN_STRICT=1 (the tests) re-raises instead."""

    @functools.wraps(fn)
    def wrapper(self, *args, **kwargs):
        if not self.enabled:
            return None
        try:
            return fn(self, *args, **kwargs)
        except Exception:
            if self._strict:
                raise
            if fn.__name__ not in _warned:
                _warned.add(fn.__name__)
                log.exception("rerun: %s failed; recording goes on without it", fn.__name__)
            return None

    return wrapper


# ---------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------


def _forced_off(env: Mapping[str, str]) -> bool:
    return env.get("RERUN", "").strip().lower() in ("off", "0", "false", "no")


def launch_env(out_dir, mode: str = "file", connect: str | None = None,
               app_id: str = DEFAULT_APP) -> dict[str, str]:
    """RTT_RERUN_* for every child of one run: a fresh recording id, spool under out_dir.

    Leftover spool files of an earlier run in the same directory are removed here, so
    `finish` merges only this run's."""
    if mode not in RERUN_MODES:
        raise ValueError(f"rerun mode must be one of {RERUN_MODES}, got {mode!r}")
    if _forced_off(os.environ):
        mode = "off"
    if mode == "off":
        return {"RTT_RERUN": "off"}
    spool = Path(out_dir) / SPOOL_DIRNAME
    spool.mkdir(parents=True, exist_ok=True)
    for old in spool.glob("*.rrd"):
        old.unlink()
    env = {"RTT_RERUN": mode, "RTT_RERUN_APP": app_id,
           "RTT_RERUN_RECORDING": f"rtt-{uuid.uuid4()}", "RTT_RERUN_DIR": str(spool)}
    if mode == "live":
        env["RTT_RERUN_CONNECT"] = connect or DEFAULT_CONNECT
    return env


@dataclass(frozen=True)
class ZoneLook:
    """A zone as every picture draws it: its centre and the semi-axes of its danger region
    {φ ≥ recover ε} (tracking.zones.danger_semi_axes), as report.png does."""

    mean: tuple[float, float]
    semi_axes: tuple[float, float]


def zone_label(name: str) -> str:
    """"sensing0" → "S0", "comm1" → "C1": the short name both pictures print."""
    sensing = name.startswith("sensing")
    return ("S" if sensing else "C") + name.removeprefix("sensing").removeprefix("comm")


def zone_table(scenario) -> dict[str, ZoneLook]:
    """Zone name ("sensing0", "comm1", as in events) → how the scenario's zone is drawn."""
    eps = scenario.attack.recover_eps
    out: dict[str, ZoneLook] = {}
    named = ([(sensing_zone(l), z) for l, z in enumerate(scenario.sensing_zones)]
             + [(comm_zone(k), z) for k, z in enumerate(scenario.comm_zones)])
    for name, z in named:
        out[name] = ZoneLook(tuple(z.mean), danger_semi_axes(z.mean, z.cov, eps))
    return out


def _safe_name(process: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", process) or "process"


def _endpoint(url: str) -> tuple[str, int]:
    u = urlsplit(url)
    default = 443 if u.scheme in ("rerun", "rerun+https") else 9876
    return u.hostname or "127.0.0.1", u.port or default


def _reachable(url: str, timeout: float) -> bool:
    try:
        host, port = _endpoint(url)
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


# ---------------------------------------------------------------------------------------
# the recorder
# ---------------------------------------------------------------------------------------


class Recorder:
    """One process's recording. When disabled every method returns at its first line."""

    def __init__(self, process: str, mode: str = "off", *, app_id: str = DEFAULT_APP,
                 recording_id: str | None = None, spool_dir=None,
                 connect: str | None = None, zones: Mapping[str, object] | None = None,
                 primary: bool = False, strict: bool = False):
        self.process = _safe_name(process)
        self.mode = mode if mode in RERUN_MODES else "off"
        self.zones = dict(zones or {})
        self.primary = primary
        self._strict = strict
        self._file: rr.RecordingStream | None = None
        self._live: rr.RecordingStream | None = None
        self._lock = threading.Lock()
        self._statics: list[tuple[str, tuple]] = []
        self._stop = threading.Event()
        self._live_thread: threading.Thread | None = None
        self._shown_dead: set[int] = set()  # robots the world last drew as dead
        self.path: Path | None = None
        self.recording_id = recording_id or f"rtt-{uuid.uuid4()}"
        self.app_id = app_id
        # Per-robot memory: trails, markers, which zones a coordinator has drawn.
        self._trails: dict[int, deque] = {}
        self._target_trails: list[deque] = []
        self._marks: dict[tuple[int, str], deque] = {}
        self._last_pos: dict[int, np.ndarray] = {}
        self._drawn_zones: dict[int, set[str]] = {}
        self._coordinating: dict[int, bool] = {}
        self._styled: set[str] = set()
        self._looks: dict[str, object] = {}
        self._bounds = None
        self._blueprint_sent = False  # one blueprint store per recording: sent once
        self._batch = _ColumnBatch(FLUSH_STEPS.get(self.mode, 25), FLUSH_S.get(self.mode, 1.0))
        self._now = (0, 0.0)
        self.enabled = False
        if self.mode == "off":
            return
        if self.mode == "file" and spool_dir is None:
            return
        if spool_dir is not None:
            spool = Path(spool_dir)
            spool.mkdir(parents=True, exist_ok=True)
            self.path = spool / f"{self.process}.rrd"
            self._file = rr.RecordingStream(app_id, recording_id=self.recording_id,
                                            send_properties=primary)
            self._file.set_sinks(rr.FileSink(str(self.path)))
        self.enabled = True
        if self.mode == "live":
            self._connect = connect or DEFAULT_CONNECT
            self._live_thread = threading.Thread(target=self._attach_live, daemon=True,
                                                 name=f"rerun-live-{self.process}")
            self._live_thread.start()

    @classmethod
    def from_env(cls, process: str, *, zones: Mapping[str, object] | None = None,
                 primary: bool = False, env: Mapping[str, str] | None = None) -> "Recorder":
        env = os.environ if env is None else env
        mode = env.get("RTT_RERUN", "file").strip().lower() or "file"
        if _forced_off(env) or mode not in RERUN_MODES:
            mode = "off"
        return cls(process, mode, app_id=env.get("RTT_RERUN_APP") or DEFAULT_APP,
                   recording_id=env.get("RTT_RERUN_RECORDING") or None,
                   spool_dir=env.get("RTT_RERUN_DIR") or None,
                   connect=env.get("RTT_RERUN_CONNECT") or None, zones=zones,
                   primary=primary, strict=env.get("RTT_RERUN_STRICT") == "1")

    @property
    def live_connected(self) -> bool:
        return self._live is not None

    # -- plumbing ------------------------------------------------------------------------
    def _streams(self) -> list[rr.RecordingStream]:
        live = self._live
        return [s for s in (self._file, live) if s is not None]

    def _at(self, step: int, t: float) -> list[rr.RecordingStream]:
        # Rerun's time context is set only for a direct log: most steps log nothing
        # directly, and set_time is not free.
        self._now = (int(step), float(t))
        return self._streams()

    def _log(self, streams, path: str, *archetypes) -> None:
        step, t = self._now
        for s in streams:
            s.set_time("step", sequence=step)
            s.set_time("sim_time", duration=t)
            s.log(path, *archetypes)

    def _static(self, path: str, *archetypes) -> None:
        # Kept for a live viewer that attaches later; static data is small and logged once.
        with self._lock:
            self._statics.append((path, archetypes))
            for s in self._streams():
                s.log(path, *archetypes, static=True)

    def _send_blueprint(self, stream: rr.RecordingStream) -> None:
        from .blueprint import default_blueprint

        stream.send_blueprint(default_blueprint(self._bounds), make_active=True,
                              make_default=True)

    def _attach_live(self) -> None:
        """Background: probe the viewer until it answers, then tee into a live stream."""
        warned = False
        while not self._stop.is_set():
            if _reachable(self._connect, LIVE_PROBE_S):
                live = rr.RecordingStream(self.app_id, recording_id=self.recording_id,
                                          send_properties=self.primary and self._file is None)
                live.set_sinks(rr.GrpcSink(self._connect))
                with self._lock:
                    if self._stop.is_set():
                        break
                    for path, arch in self._statics:
                        live.log(path, *arch, static=True)
                    if self.primary and self._blueprint_sent:
                        self._send_blueprint(live)
                    self._live = live
                log.info("rerun: %s streaming to %s", self.process, self._connect)
                return
            if not warned:
                warned = True
                log.warning("rerun: no viewer at %s; %s records to file and keeps trying",
                            self._connect, self.process)
            self._stop.wait(LIVE_RETRY_S)

    def _put(self, streams, path: str, look, full, cls, field: str, value) -> None:
        """Colours, radii and labels persist in Rerun until re-logged, and building them
        is most of a log call's cost: send them only when `look` changes; otherwise the
        one changing field goes into the column batch."""
        if self._looks.get(path) != look:
            self._looks[path] = look
            self._log(streams, path, full())
        else:
            self._batch.add(path, cls, field, self._now, value)

    def _scalar(self, path: str, value: float) -> None:
        self._batch.add(path, rr.Scalars, "scalars", self._now, [float(value)])

    def _end_step(self) -> None:
        self._batch.flush_some(self._streams(), self._now[0])

    def _forget_looks(self, prefix: str) -> None:
        for path in [p for p in self._looks if p.startswith(prefix)]:
            del self._looks[path]

    def _style(self, streams, path: str, color, name: str, width: float = 1.5) -> None:
        if path in self._styled:
            return
        self._styled.add(path)
        self._static(path, rr.SeriesLines(colors=[_rgba(color, 255)], names=[name],
                                          widths=[width]))

    # -- the scene -----------------------------------------------------------------------
    @_guarded
    def static_scene(self, bounds, zones_truth: Mapping[str, object] | None = None,
                     title: str | None = None) -> None:
        """Map outline and every zone's truth, dimmed. `bounds` is a scenario `Bounds` or
        ((x0, x1), (y0, y1)); `zones_truth` maps zone name → `ZoneLook` (`zone_table`)."""
        bx, by = (bounds.x, bounds.y) if hasattr(bounds, "x") else bounds
        self._bounds = (tuple(map(float, bx)), tuple(map(float, by)))
        if self.primary and not self._blueprint_sent:
            with self._lock:
                self._blueprint_sent = True
                for s in self._streams():
                    self._send_blueprint(s)
        self._static("world", rr.Transform3D(scale=geometry.MAP_MIRROR))
        self._static("world/bounds", rr.LineStrips2D([geometry.bounds_polyline(bx, by)],
                                                      colors=[(200, 200, 200, 255)],
                                                      radii=[0.02]))
        zones = self.zones if zones_truth is None else dict(zones_truth)
        self.zones = {**self.zones, **zones}
        for name, z in zones.items():
            for part, archetype in self._zone_archetypes(name, z, truth=True).items():
                self._static(f"world/zones_truth/{name}/{part}", archetype)
        for key, color in (("trace", (241, 196, 15)), ("mse", (231, 76, 60)),
                           ("nees", (52, 152, 219))):
            self._style(None, f"plots/{key}", color, key, 2.0)
        if title and self._file is not None:
            self._file.send_recording_name(title)

    def _zone_archetypes(self, name: str, zone: ZoneLook, truth: bool) -> dict:
        """The parts of a zone, by entity name: the danger region's outline (as report.png
        draws it: dashed there when hidden, here dimmed), its label above it as report.png
        puts it, and for a known zone a pale disc of the same area under everything."""
        mean, semi = zone.mean, zone.semi_axes
        ring = geometry.axis_ellipse(mean, (semi[0] ** 2, semi[1] ** 2), 1.0)
        color = COMM_RGB if name.startswith("comm") else SENSING_RGB
        # A label takes its point's colour, so it gets a point of its own: on the pale
        # disc it was pale grey on grey.
        top = (mean[0], mean[1] + semi[1])
        if truth:
            # A dimmed ring, no fill: the hidden truth must not hide the map. (Translucent
            # point fills render dark in Rerun's 2D view, so none are used.)
            dim = _mix(color, 0.45)
            return {
                "fill": rr.Points2D([mean], radii=[0.03], colors=[dim], labels=[name],
                                    show_labels=False, draw_order=1.0),
                "outline": rr.LineStrips2D([ring], colors=[dim], radii=[0.008],
                                           draw_order=1.0),
                "label": rr.Points2D([top], radii=[0.01], colors=[dim],
                                     labels=[zone_label(name)], show_labels=True,
                                     draw_order=1.0)}
        return {
            "fill": rr.Points2D([mean], radii=[math.sqrt(semi[0] * semi[1])],
                                colors=[_mix(color, 0.22)], labels=[name], show_labels=False,
                                draw_order=0.5),
            "outline": rr.LineStrips2D([ring], colors=[_rgba(color, 255)], radii=[0.02],
                                       draw_order=2.0),
            "label": rr.Points2D([top], radii=[0.02], colors=[_rgba(color, 255)],
                                 labels=[zone_label(name)], show_labels=True, draw_order=2.0)}

    # -- the world / referee -------------------------------------------------------------
    @_guarded
    def world_step(self, step: int, t: float, truth, groups: Iterable[Iterable[int]] = (),
                   metrics_row: Mapping[str, float | None] | None = None, *,
                   positions: Mapping[int, object] | None = None, team_means=None,
                   team_covs=None, dead: Iterable[int] = ()) -> None:
        """Truth, the team estimate, the radio's groups, the referee's numbers.

        `metrics_row`: {"trace": x, "mse": y, "nees": z, ...}; None values are gaps.
        `positions`: robot id → position (for links and dead robots)."""
        streams = self._at(step, t)
        truth = np.asarray(truth, float).reshape(-1, 2)
        if len(self._target_trails) != len(truth):
            self._target_trails = [deque(maxlen=TRAIL_STEPS) for _ in truth]
        for j, p in enumerate(truth):
            self._put(streams, f"world/targets/target{j}", 0,
                      lambda: rr.Points2D([p], radii=[TARGET_RADIUS], colors=[TARGET_RGB],
                                          labels=[f"t{j}"], draw_order=5.0),
                      rr.Points2D, "positions", [p])
            self._target_trails[j].append(p)
        if step % TRAIL_EVERY == 0:
            trails = [np.asarray(d) for d in self._target_trails]
            self._put(streams, "world/trails/targets", len(trails),
                      lambda: rr.LineStrips2D(trails, colors=[(90, 90, 90)],
                                              radii=[0.01]),
                      rr.LineStrips2D, "strips", trails)
        if team_means is not None and team_covs is not None:
            self._estimate(streams, "world/team_estimate", team_means, team_covs,
                           _rgba(TEAM_ESTIMATE_COLOR, 255))
        dead = {int(i) for i in dead}
        if positions is not None:
            pos = {int(i): np.asarray(p, float) for i, p in positions.items()}
            # Every pair of a group, as one (pairs, 2, 2) array: 120 np.stack calls a step
            # at 16 robots made the world fall behind real time.
            pairs = [(a, b) for g in groups for a in g for b in g
                     if a < b and a in pos and b in pos]
            ends = np.array([(pos[a], pos[b]) for a, b in pairs], float).reshape(-1, 2, 2)
            strips = list(ends)
            self._put(streams, "world/links", 0,
                      lambda: rr.LineStrips2D(strips, colors=[LINK_COLOR], radii=[0.012]),
                      rr.LineStrips2D, "strips", strips)
            for i in sorted(dead - self._shown_dead):
                if i in pos:
                    # Once, when it stops reporting (re-logging every step cost ~1 ms a
                    # robot); forgetting its look makes its next report log it in full.
                    self._looks.pop(f"world/robots/robot{i}", None)
                    self._log(streams, f"world/robots/robot{i}",
                              rr.Points2D([pos[i]], radii=[ROBOT_RADIUS],
                                          colors=[MODE_COLORS["dead"]],
                                          labels=[f"r{i} dead"], draw_order=6.0))
        self._shown_dead = dead
        for i in dead:
            self._scalar(f"plots/mode/robot{int(i)}", MODE_CODES["dead"])
        for key, v in (metrics_row or {}).items():
            if v is None or isinstance(v, (str, bytes, bool)) or not np.isscalar(v):
                continue
            if np.isfinite(v):
                self._scalar(f"plots/{key}", v)
        self._end_step()

    def _estimate(self, streams, path: str, means, covs, color) -> None:
        means = np.asarray(means, float).reshape(-1, 2)
        covs = np.asarray(covs, float).reshape(-1, 2, 2)
        look = (len(means), color)
        self._put(streams, f"{path}/means", look,
                  lambda: rr.Points2D(means, radii=[0.04], colors=[color],
                                      labels=[f"t{j}" for j in range(len(means))],
                                      show_labels=False, draw_order=7.0),
                  rr.Points2D, "positions", means)
        # Ellipses are drawn at flush time, all rows in one vectorised call.
        self._put(streams, f"{path}/ellipses", look,
                  lambda: rr.LineStrips2D(geometry.ellipse_polylines(means, covs, 2.0),
                                          colors=[color], radii=[0.012], draw_order=7.0),
                  rr.LineStrips2D, "ellipses", [(m, c) for m, c in zip(means, covs)])

    @_guarded
    def warm_up(self, robots: Iterable[int] = ()) -> None:
        """Before the run starts: Rerun's first conversion of each kind of data costs
        ~20 ms (16 robot processes paying it at step 0 on two cores made steps 1 and 2 late
        for everyone). Builds one of each (logging nothing) and logs the robots' static
        plot styles, which their first steps would log anyway."""
        p = np.zeros((3, 2))
        rr.Points2D(p, radii=[0.1], colors=[(0, 0, 0)], labels=["x"] * 3, draw_order=1.0)
        rr.LineStrips2D([p], colors=[(0, 0, 0)], radii=[0.1])
        rr.TextLog("warm-up", level="INFO")
        for cls, field, data in ((rr.Points2D, "positions", p), (rr.Scalars, "scalars", p[:, 0]),
                                 (rr.LineStrips2D, "strips", np.zeros((3, 2, 2)))):
            cls.columns(**{field: data}).partition([1, 1, 1])
        rr.TimeColumn("step", sequence=np.arange(3))
        rr.TimeColumn("sim_time", duration=np.zeros(3))
        streams = self._streams()
        for robot in robots:
            for plot in ("mode", "solve_ms", "plan_age", "robot_trace"):
                self._style(streams, f"plots/{plot}/robot{robot}", robot_rgb(robot),
                            f"robot{robot}")

    # -- a robot ---------------------------------------------------------------------------
    @_guarded
    def robot_step(self, step: int, t: float, robot: int, position, mode: str,
                   estimate_means=None, estimate_covs=None, solve_ms: float = 0.0,
                   plan_age: float = 0, known_zones: Iterable[str] | Mapping[str, object] = (),
                   is_coordinator: bool = False) -> None:
        """One robot's step. `is_coordinator`: it leads a group or plans alone (a group of
        one); then its estimate and its group's known zones are drawn. `known_zones`:
        zone names (resolved through `zones`) or a name → zone mapping."""
        streams = self._at(step, t)
        i = int(robot)
        p = np.asarray(position, float).reshape(2)
        self._last_pos[i] = p
        color = MODE_COLORS.get(mode, UNKNOWN_MODE_COLOR)
        self._put(streams, f"world/robots/robot{i}", mode,
                  lambda: rr.Points2D([p], radii=[ROBOT_RADIUS], colors=[color],
                                      labels=[f"r{i} {mode}"], draw_order=6.0),
                  rr.Points2D, "positions", [p])
        trail = self._trails.setdefault(i, deque(maxlen=TRAIL_STEPS))
        trail.append(p)
        if step % TRAIL_EVERY == 0:
            # In the robot's own colour, as report.png draws its track; the dot and its
            # label say the mode.
            strip = [np.asarray(trail)]
            self._put(streams, f"world/trails/robot{i}", 0,
                      lambda: rr.LineStrips2D(strip, colors=[robot_rgb(i)], radii=[0.012]),
                      rr.LineStrips2D, "strips", strip)
        self._style(streams, f"plots/mode/robot{i}", robot_rgb(i), f"robot{i}")
        self._scalar(f"plots/mode/robot{i}", MODE_CODES.get(mode, -1))
        self._style(streams, f"plots/solve_ms/robot{i}", robot_rgb(i), f"robot{i}")
        self._scalar(f"plots/solve_ms/robot{i}", solve_ms)
        self._style(streams, f"plots/plan_age/robot{i}", robot_rgb(i), f"robot{i}")
        self._scalar(f"plots/plan_age/robot{i}", plan_age)
        if estimate_covs is not None:
            self._style(streams, f"plots/robot_trace/robot{i}", robot_rgb(i), f"robot{i}")
            tr = float(np.trace(np.asarray(estimate_covs, float).reshape(-1, 2, 2),
                                axis1=1, axis2=2).sum())
            self._scalar(f"plots/robot_trace/robot{i}", tr)
        was = self._coordinating.get(i, False)
        self._coordinating[i] = bool(is_coordinator)
        if is_coordinator:
            if estimate_means is not None and estimate_covs is not None:
                self._estimate(streams, f"world/estimates/robot{i}", estimate_means,
                               estimate_covs, _mix(robot_rgb(i), ROBOT_ESTIMATE_TINT))
            drawn = self._drawn_zones.setdefault(i, set())
            table = known_zones if isinstance(known_zones, Mapping) else None
            for name in known_zones:
                if name in drawn:
                    continue
                zone = table[name] if table is not None else self.zones.get(name)
                if zone is None:
                    continue
                drawn.add(name)
                for part, archetype in self._zone_archetypes(name, zone, truth=False).items():
                    self._log(streams, f"world/zones_known/robot{i}/{name}/{part}", archetype)
        elif was:
            # Its group is gone (it follows another coordinator now, or is dead): so is
            # the group's drawing.
            self._drawn_zones.pop(i, None)
            self._log(streams, f"world/zones_known/robot{i}", rr.Clear(recursive=True))
            self._log(streams, f"world/estimates/robot{i}", rr.Clear(recursive=True))
            self._forget_looks(f"world/estimates/robot{i}/")
        self._end_step()

    # -- events ----------------------------------------------------------------------------
    @_guarded
    def events(self, step: int, t: float, events: Iterable, position=None,
               source: str | None = None) -> None:
        """Text rows for `events/<source>` (default this process; Event objects or
        metrics-style dicts). Attacks also leave a marker at `position`, or at the robot's
        last logged position."""
        events = list(events)
        if not events:
            return
        streams = self._at(step, t)
        marks_changed: set[tuple[int, str]] = set()
        for e in events:
            ev = _as_event(e, step)
            self._log(streams, f"events/{_safe_name(source) if source else self.process}",
                      rr.TextLog(describe(ev), level=_LEVELS.get(ev.kind, "INFO")))
            if ev.kind in ("sensing_attack", "comm_attack"):
                where = position if position is not None else self._last_pos.get(ev.robot)
                if where is None:
                    continue
                key = (ev.robot, "sensing" if ev.kind == "sensing_attack" else "comm")
                self._marks.setdefault(key, deque(maxlen=MARKS_KEPT)).append(
                    np.asarray(where, float).reshape(2))
                marks_changed.add(key)
        for robot, kind in marks_changed:
            color = SENSING_RGB if kind == "sensing" else COMM_RGB
            segs = geometry.plus_segments(np.asarray(self._marks[(robot, kind)]), PLUS_SIZE)
            self._log(streams, f"world/attacks/robot{robot}/{kind}",
                      rr.LineStrips2D(segs, colors=[_rgba(color, 255)], radii=[0.015],
                                      draw_order=8.0))

    # -- the end ---------------------------------------------------------------------------
    def close(self) -> None:
        """Flush the spool file (bounded) and let go of a live viewer without waiting on it."""
        if not self.enabled:
            return
        self.enabled = False
        self._stop.set()
        try:
            if self.primary and not self._blueprint_sent:
                self._blueprint_sent = True
                for s in self._streams():
                    self._send_blueprint(s)
            self._batch.flush(self._streams())
        except Exception:
            if self._strict:
                raise
            log.exception("rerun: the last column batch of %s was lost", self.process)
        with self._lock:
            live, self._live = self._live, None
        if live is not None:
            # A viewer that went away mid-run would hold flush/disconnect for seconds.
            def drop():
                try:
                    live.flush(timeout_sec=CLOSE_LIVE_S)
                    live.disconnect()
                except Exception:
                    pass

            th = threading.Thread(target=drop, daemon=True, name="rerun-live-close")
            th.start()
            th.join(CLOSE_LIVE_S + 0.5)
        if self._file is not None:
            try:
                self._file.flush(timeout_sec=FLUSH_FILE_S)
            finally:
                self._file.disconnect()
            self._file = None

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _ColumnBatch:
    """Per-step values of the changing fields, sent as columns: one `send_columns` per
    entity costs about what one `log` does, for all the rows. Entities are sent a share
    at a time, the ones waiting longest first, so that every entity waits about
    `max_steps` steps (at most `max_s` seconds) and no single step pays for all of them:
    the world, drawing 16 robots, spent 68 ms in one flush every 10 steps and its next
    tick waited for it."""

    def __init__(self, max_steps: int, max_s: float):
        self.max_steps, self.max_s = max_steps, max_s
        # path → (cls, field, steps, times, values, counts, first added); insertion
        # order is the order of waiting, since a sent path is re-added at the end.
        self.rows: dict[str, tuple] = {}
        self._flushed_step: int | None = None

    def add(self, path: str, cls, field: str, now: tuple[int, float], value) -> None:
        entry = self.rows.get(path)
        if entry is None or entry[0] is not cls or entry[1] != field:
            entry = self.rows[path] = (cls, field, [], [], [], [], time.monotonic())
        _, _, steps, times, values, counts, _ = entry
        steps.append(now[0])
        times.append(now[1])
        values.extend(value)
        counts.append(len(value))

    def flush_some(self, streams, step: int) -> None:
        """Send this step's share, plus any entity older than `max_s`; once a step (a
        world that draws 16 robots ends a step 17 times)."""
        if step == self._flushed_step:
            return
        self._flushed_step = step
        share = -(-len(self.rows) // max(1, self.max_steps))
        old = time.monotonic() - self.max_s
        for n, path in enumerate(list(self.rows)):
            # Old ones drain at most a second share a step: added together, they would
            # otherwise all be sent together again.
            if n >= 2 * share or (n >= share and self.rows[path][6] > old):
                break
            self._send(path, self.rows.pop(path), streams)

    def flush(self, streams) -> None:
        rows, self.rows = self.rows, {}
        for path, entry in rows.items():
            self._send(path, entry, streams)

    @staticmethod
    def _send(path: str, entry: tuple, streams) -> None:
        cls, field, steps, times, values, counts, _ = entry
        if field == "scalars":
            data = np.asarray(values, float)
        elif field == "positions":
            data = np.asarray(values, float).reshape(-1, 2)
        elif field == "ellipses":
            # A (rows·N, points, 2) array takes Rerun's one-conversion fast path.
            field = "strips"
            data = geometry.ellipse_polylines(np.array([m for m, _ in values]),
                                              np.array([c for _, c in values]), 2.0)
        elif field == "strips" and values and len({len(v) for v in values}) == 1:
            # Strips of one length (the links: 120 two-point strips a step at 16 robots)
            # as one (strips, points, 2) array: Rerun converted a list of them one by one.
            data = np.asarray(values, float).reshape(len(values), -1, 2)
        else:
            data = values
        cols = cls.columns(**{field: data}).partition(counts)
        index = [rr.TimeColumn("step", sequence=np.asarray(steps, np.int64)),
                 rr.TimeColumn("sim_time", duration=np.asarray(times, float))]
        for s in streams:
            s.send_columns(path, indexes=index, columns=cols)


_LEVELS = {"sensing_attack": "WARN", "comm_attack": "WARN", "fault": "ERROR",
           "sensing_recover": "INFO", "comm_recover": "INFO", "zone_known": "INFO",
           "leader": "DEBUG", "merge": "INFO"}

def _mix(rgb, amount: float) -> tuple[int, int, int]:
    """`amount` of the colour on white: an opaque pale tint."""
    return tuple(int(round(255 - amount * (255 - c))) for c in rgb[:3])


def _as_event(e, step: int) -> Event:
    if isinstance(e, Event):
        return e
    if isinstance(e, Mapping):
        value = e.get("term", e.get("leader", e.get("value", -1)))
        return Event(int(e.get("step", step)), int(e.get("robot", -1)), str(e["kind"]),
                     str(e.get("zone", e.get("fault", "")) or ""), int(value))
    return Event(int(getattr(e, "step", step)), int(e.robot), str(e.kind),
                 str(getattr(e, "zone", "") or ""), int(getattr(e, "value", -1)))


def describe(e: Event) -> str:
    """One line per event, e.g. 'robot1 sensing_attack sensing0'."""
    parts = [f"robot{e.robot}", e.kind]
    if e.detail:
        parts.append(e.detail)
    if e.kind == "leader" and e.value >= 0:
        parts.append(f"term {e.value}")
    elif e.kind == "merge" and e.value >= 0:
        parts.append(f"into robot{e.value}")
    elif e.value >= 0:
        parts.append(str(e.value))
    return " ".join(parts)
