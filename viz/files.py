"""After a run: merge the per-process spool files into one run.rrd; read an .rrd back."""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

from ._lazy import rr

from .recording import SPOOL_DIRNAME

MERGE_TIMEOUT_S = 300.0


class MergeError(RuntimeError):
    pass


def rerun_cli() -> list[str]:
    """The rerun CLI of the installed SDK (the one that wrote the files)."""
    return [sys.executable, "-m", "rerun_cli"]  # not `-m rerun`: that imports the SDK first


def finish(out_dir, dest=None, *, keep_spool: bool = False) -> Path | None:
    """Merge out_dir/.rerun-spool/*.rrd into `dest` (default out_dir/run.rrd) and remove
    the spool. None when nothing was recorded (rerun off). Headless; a spool file cut
    short by a killed process is merged as far as it reads."""
    out_dir = Path(out_dir)
    spool = out_dir / SPOOL_DIRNAME
    dest = Path(dest) if dest is not None else out_dir / "run.rrd"
    parts = sorted(p for p in spool.glob("*.rrd") if p.stat().st_size > 0) if spool.is_dir() else []
    if not parts:
        if spool.is_dir() and not keep_spool:
            shutil.rmtree(spool, ignore_errors=True)
        return None
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(dest.name + ".partial")
    cmd = [*rerun_cli(), "rrd", "merge", *map(str, parts), "-o", str(tmp)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=MERGE_TIMEOUT_S)
    if proc.returncode != 0:
        # A SIGKILLed process leaves a file without its footer, maybe mid-message.
        proc = subprocess.run([*cmd, "--continue-on-error"], capture_output=True, text=True,
                              timeout=MERGE_TIMEOUT_S)
    if proc.returncode != 0 or not tmp.exists():
        tmp.unlink(missing_ok=True)
        raise MergeError(f"rerun rrd merge failed ({proc.returncode}); spool kept in {spool}:\n"
                         + proc.stderr[-2000:])
    tmp.replace(dest)
    if not keep_spool:
        shutil.rmtree(spool, ignore_errors=True)
    return dest


def read_summary(rrd) -> dict:
    """What a recording holds, for tests and quick checks:

    recordings   [(application_id, recording_id)]
    blueprints   number of blueprint stores
    entities     sorted entity paths (no leading '/', properties excluded)
    static       sorted paths with static data
    scalars      {path: [(step, value)] sorted by step}
    text         [{process, step, level, text}] from events/<process>, by step
    strips       {path: [strip, ...]} of static LineStrips2D, each strip [[x, y], ...]
    points       {path: [[x, y], ...]} the last Points2D positions logged at each path
    transforms   {path: [sx, sy, sz]} the static Transform3D scale at each path
    """
    reader = rr.chunk.RrdReader(str(rrd))
    entities: set[str] = set()
    static: set[str] = set()
    scalars: dict[str, list[tuple[int, float]]] = defaultdict(list)
    text: list[dict] = []
    strips: dict[str, list] = {}
    points: dict[str, list] = {}
    transforms: dict[str, list] = {}
    stores = reader.recordings()
    for store in stores:
        for chunk in reader.stream(store=store):
            path = chunk.entity_path.lstrip("/")
            if path.startswith("__"):
                continue
            entities.add(path)
            if chunk.is_static:
                static.add(path)
            rb = chunk.to_record_batch()
            names = rb.schema.names
            steps = rb.column("step").to_pylist() if "step" in names else [None] * rb.num_rows
            if "Scalars:scalars" in names:
                for s, v in zip(steps, rb.column("Scalars:scalars").to_pylist()):
                    if v:
                        scalars[path].append((s, float(v[0])))
            if chunk.is_static and "LineStrips2D:strips" in names:
                for row in rb.column("LineStrips2D:strips").to_pylist():
                    if row:
                        strips[path] = row
            if "Points2D:positions" in names:
                rows = [r for r in rb.column("Points2D:positions").to_pylist() if r]
                if rows:
                    points[path] = rows[-1]
            if chunk.is_static and "Transform3D:scale" in names:
                for row in rb.column("Transform3D:scale").to_pylist():
                    if row:
                        transforms[path] = row[0]
            if "TextLog:text" in names and path.startswith("events/"):
                levels = (rb.column("TextLog:level").to_pylist() if "TextLog:level" in names
                          else [None] * rb.num_rows)
                for s, tx, lv in zip(steps, rb.column("TextLog:text").to_pylist(), levels):
                    if tx:
                        text.append({"process": path.split("/", 1)[1], "step": s,
                                     "level": lv[0] if lv else None, "text": tx[0]})
    for v in scalars.values():
        v.sort(key=lambda x: (x[0] is None, x[0] or 0))
    text.sort(key=lambda r: (r["step"] is None, r["step"] or 0, r["process"]))
    return {"recordings": [(s.application_id, s.recording_id) for s in stores],
            "blueprints": len(reader.blueprints()), "entities": sorted(entities),
            "static": sorted(static), "scalars": dict(scalars), "text": text,
            "strips": strips, "points": points, "transforms": transforms}
