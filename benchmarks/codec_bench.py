"""Codec benchmark: encode and decode (with full validation) of typical payloads.

    .venv/bin/python benchmarks/codec_bench.py [--n 5000] [--old-rev REV]

Messages: a Measurement with 16 readings (and 2 zones), a GroupEstimate of 16 targets
(3 zones, 2 includes), a Report of 16 targets (4 members, 2 events). Each call is timed on
its own (`perf_counter_ns`, its own overhead is printed); the figures are median and p95 µs
per call. Decode is `codec.decode(key, payload)`: key parsing, validation, sender checks,
no replay state.

`--old-rev`: also time the hand-validated codec of that git revision (transport/codec.py,
messages.py and keys.py of the revision, loaded from a temporary copy) in the same run, for
a ratio. The last revision with it is c3c6919; a revision whose codec is already the msgspec
one is reported and skipped.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from transport import codec, keys  # noqa: E402
from transport import messages  # noqa: E402

RUN = "bench"


def build(m):
    """The three payload messages, from the messages module `m` (new or old)."""
    zones = [m.ZoneInfo("sensing", 0, [1.0, 2.0], [0.3, 0.3], 0.2),
             m.ZoneInfo("comm", 1, [-3.0, 4.0], [0.2, 0.25], 0.5),
             m.ZoneInfo("sensing", 2, [5.0, -1.0], [0.4, 0.3], 0.1)]
    readings = [(j, 1.0 + 0.37 * j, math.remainder(0.41 * j, 2 * math.pi)) for j in range(16)]
    means = [[0.5 * j, -0.25 * j + 1.0] for j in range(16)]
    covs = [[0.2 + 0.01 * j, 0.01, 0.3 + 0.02 * j] for j in range(16)]
    meas = m.Measurement(3, 120, [1.25, -0.75], True, readings, zones[:2], 4, 119, False,
                         src="robot/3", seq=1_700_000_000_000_000, t=12.0)
    est = m.GroupEstimate(4, 120, [0, 1, 2, 3], means, covs, zones, [0, 4], [[1, 3], [2, 3]],
                          src="robot/0", seq=1_700_000_000_000_001, t=12.0)
    events = [m.EventInfo("leader", 3, 120, "", 4), m.EventInfo("zone_known", 3, 118, "sensing0", -1)]
    report = m.Report(3, 120, "nominal", 0, 4, [0, 1, 2, 3], means, covs, 0.0, 1, [1.3, -0.7],
                      [0.05, 0.05], events, 0, src="robot/3", seq=1_700_000_000_000_002, t=12.0)
    return [("Measurement, 16 readings", keys.robot_meas(RUN, 3), meas),
            ("GroupEstimate, 16 targets", keys.group_estimate(RUN, 0), est),
            ("Report, 16 targets", keys.report(RUN, 3), report)]


def timings(fn, arg, n: int) -> list[float]:
    for _ in range(min(n, 500)):  # warm up
        fn(*arg)
    clock = time.perf_counter_ns
    out = []
    gc.disable()
    try:
        for _ in range(n):
            t0 = clock()
            fn(*arg)
            out.append((clock() - t0) / 1000.0)
    finally:
        gc.enable()
    return out


def stats(values: list[float]) -> tuple[float, float]:
    s = sorted(values)
    return statistics.median(s), s[min(len(s) - 1, int(0.95 * len(s)))]


def load_old(rev: str):
    """(codec, messages) of `rev`, imported from a temporary package; None if not the old one."""
    files = {}
    for name in ("codec", "messages", "keys"):
        try:
            files[name] = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:transport/{name}.py"],
                                         check=True, capture_output=True, text=True).stdout
        except (OSError, subprocess.CalledProcessError) as e:
            print(f"old codec: cannot read {rev}:transport/{name}.py ({e})")
            return None
    if "_SCHEMAS" not in files["codec"]:
        print(f"old codec: {rev} already has the msgspec codec (the last hand-validated one is c3c6919)")
        return None
    tmp = Path(tempfile.mkdtemp(prefix="rtt-old-codec-"))
    pkg = tmp / "rtt_old_transport"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name, text in files.items():
        (pkg / f"{name}.py").write_text(text)
    sys.path.insert(0, str(tmp))
    return (importlib.import_module("rtt_old_transport.codec"),
            importlib.import_module("rtt_old_transport.messages"))


def measure(cdc, msgs, n: int) -> dict:
    out = {}
    for label, key, msg in msgs:
        payload = cdc.encode(msg)
        cdc.decode(key, payload)  # valid, or the benchmark is wrong
        out[label] = (len(payload), stats(timings(cdc.encode, (msg,), n)),
                      stats(timings(cdc.decode, (key, payload), n)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=5000, help="timed calls per figure")
    ap.add_argument("--old-rev", default="HEAD", help="git revision of the old codec ('' = skip)")
    a = ap.parse_args()

    overhead = stats(timings(lambda: None, (), a.n))[0]
    new = measure(codec, build(messages), a.n)
    old_mods = load_old(a.old_rev) if a.old_rev else None
    old = measure(old_mods[0], build(old_mods[1]), a.n) if old_mods else None

    print(f"timer + call overhead ≈ {overhead:.2f} µs per call (included below); n = {a.n}")
    print(f"{'message':27s} {'bytes':>5s}  {'encode med/p95 µs':>18s}  {'decode med/p95 µs':>18s}"
          + ("   old encode / decode med/p95 µs    ratio old/new enc, dec (median)" if old else ""))
    for label, (size, enc, dec) in new.items():
        line = f"{label:27s} {size:5d}  {enc[0]:8.2f} /{enc[1]:8.2f}  {dec[0]:8.2f} /{dec[1]:8.2f}"
        if old:
            _, oenc, odec = old[label]
            line += (f"   {oenc[0]:7.2f} /{oenc[1]:7.2f}  {odec[0]:7.2f} /{odec[1]:7.2f}"
                     f"    ×{oenc[0] / enc[0]:.1f}, ×{odec[0] / dec[0]:.1f}")
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
