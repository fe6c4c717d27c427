"""The README's claim that dependencies point one way, checked on every import statement
(function-level ones included): tracking ← transport ← coordinator ← agents ←
sim_backend / hardware ← rtt, with viz an observer that nothing below rtt imports."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# What each package may import of the others.
MAY_IMPORT = {
    "tracking": set(),
    "transport": {"tracking"},
    "coordinator": {"tracking", "transport"},
    "agents": {"tracking", "transport", "coordinator"},
    "sim_backend": {"tracking", "transport", "coordinator", "agents"},
    "hardware": {"tracking", "transport", "coordinator", "agents"},
    "viz": {"tracking"},
    "rtt": {"tracking", "transport", "coordinator", "agents", "sim_backend", "hardware", "viz"},
}


def _imports(path: Path) -> set[str]:
    """Top-level names of every package a module imports (absolute imports)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_no_package_imports_one_above_it(package):
    wrong = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in _imports(path) & set(MAY_IMPORT):
            if name != package and name not in MAY_IMPORT[package]:
                wrong.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not wrong, wrong


def test_the_check_sees_a_function_level_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def main():\n    from rtt.scenarios_cmd import load_or_exit\n")
    assert "rtt" in _imports(f)


def test_null_observer_has_the_recorders_drawing_calls():
    """The world draws through `NullObserver`'s interface and is handed a viz.Recorder:
    a call the recorder lacks, or whose parameters differ, breaks a recorded run only."""
    from sim_backend.observer import NullObserver
    from viz import Recorder

    for name, fn in inspect.getmembers(NullObserver, inspect.isfunction):
        if name.startswith("_"):
            continue
        mine = list(inspect.signature(fn).parameters)
        theirs = list(inspect.signature(getattr(Recorder, name)).parameters)
        assert mine == theirs, (name, mine, theirs)


# What doing I/O takes in Python, beyond reading a scenario file (pathlib, yaml).
IO_MODULES = {"subprocess", "fcntl", "tempfile", "shutil", "socket", "threading",
              "multiprocessing", "zenoh", "os"}


def test_tracking_does_no_io():
    """The README's "the paper's math, no I/O": planner compilation (gcc, a file lock, a
    background process, chdir) used to live in tracking/planner_build.py."""
    wrong = [f"{path.relative_to(ROOT)} imports {name}"
             for path in sorted((ROOT / "tracking").rglob("*.py"))
             for name in sorted(_imports(path) & IO_MODULES)]
    assert not wrong, wrong
