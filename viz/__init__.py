"""Rerun views of a run: one recording from every process, merged into DIR/run.rrd.

See `viz.recording` for the API, the environment it travels by and the entity paths.
Depends on `tracking` and `rerun` only.
"""

from .files import MergeError, finish, read_summary
from .geometry import ellipse_axes, ellipse_polyline, ellipse_polylines
from .recording import (DEFAULT_CONNECT, MODE_CODES, MODE_COLORS, Recorder, launch_env,
                        zone_label, zone_table)

__all__ = ["DEFAULT_CONNECT", "MODE_CODES", "MODE_COLORS", "MergeError", "Recorder",
           "ellipse_axes", "ellipse_polyline", "ellipse_polylines", "finish", "launch_env",
           "read_summary", "zone_label", "zone_table"]
