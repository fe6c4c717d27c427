"""`rtt` command line. Each subcommand lives in its own module and registers itself here."""

from __future__ import annotations

import argparse
import faulthandler
import os
import signal
import sys

import rtt

# Modules that add a subcommand: each has `register(subparsers)` which adds its parser and
# sets `func` (a callable taking the parsed args and returning an exit status).
_COMMANDS = [
    "rtt.run_cmd",
    "rtt.scenarios_cmd",
    "rtt.plan_bench",
    "rtt.plan_build_cmd",  # rtt plan-build
    "rtt.process_cmds",
    "rtt.bench_cmd",  # rtt bench
    "rtt.chaos_cmd",  # rtt chaos
    "rtt.view_cmd",  # rtt view
    "rtt.hardware_cmds",  # rtt gateway, rtt estop
    "rtt.deploy_cmds",  # rtt launch, rtt router
]


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(
        prog="rtt",
        description="Resilient multi-robot target tracking with sensing and communication "
        "danger zones.",
    )
    parser.add_argument("--version", action="version", version=f"rtt {rtt.version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        # Every module is there: one that failed to import used to vanish from `--help`
        # without a word; now its error is the error.
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from rtt.zygote import DIE_WITH_ENV, die_with_parent, ignore_interrupts

    parent = os.environ.pop(DIE_WITH_ENV, "")  # popped: its own children are not its parent's
    if parent.isdigit():
        die_with_parent(int(parent))
        ignore_interrupts()
    # `kill -USR1 PID` writes every thread's Python stack to the process's stderr (its log
    # under a launcher): how a hung process tells where it hangs, on a flight or in CI.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
