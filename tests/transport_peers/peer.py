"""A small transport peer for tests: run as a separate OS process.

    python peer.py --run RUN --settings JSON --robot N --mode publish|alive|stream [--count K]

publish: wait for a subscriber on robot/N/health, send K Healths (steps 1..K), then idle.
alive:   declare the liveliness token alive/robot/N, print "ready", then idle.
stream:  wait for a subscriber on robot/N/meas, send K Measurements every --period s with
         t = wall-clock time (the receiver measures one-way latency), then idle.
Idle means: block until stdin closes, so the parent decides when we go (or kills us).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from transport import Bus, Health, Measurement, keys
from transport.config import settings_from_dict


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", required=True)
    ap.add_argument("--settings", required=True)
    ap.add_argument("--robot", type=int, default=1)
    ap.add_argument("--mode", choices=["publish", "alive", "stream"], required=True)
    ap.add_argument("--count", type=int, default=1)
    ap.add_argument("--period", type=float, default=0.01)
    ap.add_argument("--batch", action="store_true", help="publish with express=False")
    a = ap.parse_args()
    settings = settings_from_dict(json.loads(a.settings))
    alive = ("robot", a.robot) if a.mode == "alive" else None
    with Bus(settings, a.run, keys.robot_sender(a.robot), alive=alive, express=not a.batch) as bus:
        if a.mode == "publish":
            key = keys.robot_health(a.run, a.robot)
            if not bus.wait_matching(key, 15.0):
                print("no subscriber", flush=True)
                return 2
            for step in range(1, a.count + 1):
                bus.publish(key, Health(a.robot, step, "nominal", 0, [a.robot], 0, t=0.1 * step))
        elif a.mode == "stream":
            key = keys.robot_meas(a.run, a.robot)
            if not bus.wait_matching(key, 15.0):
                print("no subscriber", flush=True)
                return 2
            readings = [(j, 1.0 + 0.1 * j, 0.1 * j) for j in range(4)]
            next_t = time.perf_counter()
            for step in range(1, a.count + 1):
                bus.publish(key, Measurement(a.robot, step, [0.5, -0.5], True, readings, t=time.time()))
                next_t += a.period
                time.sleep(max(0.0, next_t - time.perf_counter()))  # a sender's pacing, not a test wait
        print("ready", flush=True)
        sys.stdin.read()
    return 0


if __name__ == "__main__":
    sys.exit(main())
