"""The targets' truth on a hardware run: the freshest motion-capture `TargetFeed`
(`rtt/<run>/hw/targets`, published by the gateway from the target bodies), for the world
process (`rtt world --targets-from-mocap`), which then publishes and scores against the real
targets instead of its simulated ones. The world (sim_backend) never imports hardware: it is
handed `latest`, a plain callable."""

from __future__ import annotations

import dataclasses
import logging
import threading
import time

import numpy as np

from transport.config import SessionSettings

from . import messages as hm
from .channel import HwChannel
from .crazyflie_backend import FEED_FRESH_S

log = logging.getLogger("rtt.hw.truth")



class MocapTruth:
    def __init__(self, settings: SessionSettings, run: str, n_targets: int):
        self.n = n_targets
        self.ch = HwChannel(dataclasses.replace(settings, listen=[]), run, "world-mocap").open()
        self._lock = threading.Lock()
        self._feed: tuple[float, np.ndarray] | None = None
        self.wrong_size = 0
        self._stop = threading.Event()
        try:
            self.ch.subscribe(hm.targets_key(run))
            self._thread = threading.Thread(target=self._read, daemon=True, name="mocap-truth")
            self._thread.start()
        except BaseException:
            self.ch.close()
            raise

    def latest(self) -> np.ndarray | None:
        """The targets' positions (N×2) from a feed under 0.5 s old, else None."""
        with self._lock:
            feed = self._feed
        if feed is None or time.monotonic() - feed[0] > FEED_FRESH_S:
            return None
        return feed[1].copy()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                item = self.ch.recv(0.2)
            except Exception as exc:
                # a reader gone quiet would leave the world on simulated targets unsaid
                if not self._stop.is_set():
                    log.warning("target feed reader stopped: %s", exc)
                return
            if item is None or not isinstance(item[1], hm.TargetFeed):
                continue
            pos = np.array(item[1].positions, float).reshape(-1, 2)
            if len(pos) != self.n:  # not this scenario's targets: dropped, counted, said once
                self.wrong_size += 1
                if self.wrong_size == 1:
                    log.warning("target feed with %d positions, the scenario has %d: ignored",
                                len(pos), self.n)
                continue
            with self._lock:
                self._feed = (time.monotonic(), pos)

    def close(self) -> None:
        self._stop.set()
        try:
            self._thread.join(1.0)
        finally:
            self.ch.close()
