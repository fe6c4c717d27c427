"""Rerun, imported on first use.

Importing rerun takes ~0.6 s of CPU, most of an agent's start-up; 16 agents starting at
once on 2 cores paid ~5 s of wall time for it even with recording off (`--no-rerun`).
"""

from __future__ import annotations

import importlib


class LazyModule:
    def __init__(self, name: str):
        self._name = name
        self._module = None

    def __getattr__(self, attr: str):
        if self._module is None:
            self._module = importlib.import_module(self._name)
        return getattr(self._module, attr)


rr = LazyModule("rerun")
