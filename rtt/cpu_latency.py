"""Keep this machine's CPUs out of deep idle while a team runs (Linux PM QoS).

A robot process sleeps between its messages. An idle CPU is put to sleep too (a C-state on
a laptop; on a VM a halt that hands the core back to the host), and waking it costs more
than the latency of the wake-up: the next computation runs on cold caches and a slower
clock. Measured on the 2-core VM this was built on (`benchmarks/runtime_bench.py --only
wake`, five runs): the coordinator's group step took 1.7–2.7× the CPU time after a 3 ms
sleep that it took back to back, but also 1.2–1.9× after a 3 ms busy wait, so part of it
is the VM's host, which no setting here reaches (docs/runtime.md).

While a process holds /dev/cpu_dma_latency open with 0 written to it, the kernel keeps
every CPU in its shallowest idle state (polling): the standard knob of real-time Linux
(`cyclictest` holds it the same way). Closing the file releases it, so a run that crashes
releases it too. The price: idle cores spin, so a laptop draws more power while a run is on.

Both clocks hold it: a lockstep step waits for each message in turn, and a sleeping CPU
slows every hop (lockstep `sensing`, 8 alternating pairs of runs: median step 2.72 ms with
it against 3.16 ms without; on this VM the gain is smaller than its swing from run to run,
docs/runtime.md). Writing to the device needs root or a udev rule
(deploy/flight-test.md). Modes:
- `auto`: hold it when it can be opened, else run without (the outcome says why);
- `on`: hold it, or refuse to start the run;
- `off`: never touch it.
"""

from __future__ import annotations

import contextlib
import struct
from typing import Iterator

DEVICE = "/dev/cpu_dma_latency"
MODES = ("auto", "on", "off")
HELD = "held"
OFF = "off"


class CpuLatencyError(RuntimeError):
    """`on` was asked for and the request cannot be held."""


@contextlib.contextmanager
def held(mode: str, device: str = DEVICE) -> Iterator[str]:
    """Hold the CPU latency request for the block's duration. Yields the outcome: "held",
    "off", or "unavailable: <why>" (`auto` only; `on` raises CpuLatencyError instead)."""
    if mode not in MODES:
        raise ValueError(f"cpu latency mode {mode!r}: one of {', '.join(MODES)}")
    if mode == OFF:
        yield OFF
        return
    f, why = _request(device)
    if f is None:
        if mode == "on":
            raise CpuLatencyError(why)
        yield f"unavailable: {why}"
        return
    with f:
        yield HELD


def _request(device: str):
    """(the open device with the request written, "") or (None, why not)."""
    try:
        f = open(device, "wb", buffering=0)
    except OSError as exc:
        return None, f"cannot open {device}: {exc.strerror or exc}"
    try:
        f.write(struct.pack("=i", 0))  # µs of wake-up latency the run tolerates
    except OSError as exc:
        f.close()
        return None, f"cannot write {device}: {exc.strerror or exc}"
    return f, ""
