"""`rtt estop`: stop every drone of every gateway it can reach, now.

The e-stop is a Zenoh publication on `rtt/<run>/hw/estop`; each gateway subscribes to
`rtt/*/hw/estop` and, on any sample, sends each of its drones the supervisor's emergency
stop (motors off, drone locked until rebooted) and a stop setpoint, repeated for 0.5 s.
The message is repeated here too, because a freshly opened session's links come up in the
background: the first publication can precede the first link.
"""

from __future__ import annotations

import time

from transport.config import SessionSettings

from . import messages as hm
from .channel import HwChannel


def send_estop(settings: SessionSettings, run: str, reason: str = "operator",
               repeat_s: float = 1.0, wait_s: float = 2.0) -> bool:
    """Publish the e-stop until `repeat_s` after a gateway was first matched (or `wait_s`
    without one). True when at least one gateway was listening."""
    key = hm.estop_key(run)
    with HwChannel(settings, run, "estop") as ch:
        ch.publish(key, hm.Estop(reason))  # in case a link is already up
        matched = ch.wait_matching(key, wait_s)
        end = time.monotonic() + (repeat_s if matched else 0.0)
        while True:
            ch.publish(key, hm.Estop(reason))
            if time.monotonic() >= end:
                break
            time.sleep(0.05)
        return matched
