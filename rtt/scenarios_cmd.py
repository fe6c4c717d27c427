"""`rtt scenarios`: list, show, check and generate scenario files."""

from __future__ import annotations

import argparse
import sys

from tracking.scenario import (
    Scenario,
    ScenarioError,
    dump_yaml,
    load_scenario,
    make_scenario,
    scenario_to_dict,
    shipped_scenarios,
)


def load_or_exit(name_or_path: str) -> Scenario:
    """The scenario, or its one-line error on stderr and exit status 2 (bad input, no traceback)."""
    try:
        return load_scenario(name_or_path)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        raise SystemExit(2) from None


def _count(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value
    return parse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "scenarios",
        help="list, show, check or generate scenarios",
        description="Without an action, list the shipped scenarios with their descriptions.",
    )
    p.set_defaults(func=_cmd_list)
    actions = p.add_subparsers(dest="action", metavar="ACTION")

    show = actions.add_parser("show", help="print a scenario, every default resolved, as YAML",
                              description="Print a scenario with every default written out.")
    show.add_argument("scenario", metavar="NAME", help="shipped scenario name or path to a .yaml file")
    show.set_defaults(func=_cmd_show)

    check = actions.add_parser(
        "check", help="validate scenario files",
        description="Validate each file: 'ok FILE' on stdout, or its one-line error on stderr. "
                    "Exit status 2 if any file is invalid.")
    check.add_argument("files", metavar="FILE", nargs="+", help="scenario file (or shipped name)")
    check.set_defaults(func=_cmd_check)

    make = actions.add_parser(
        "make", help="print a generated scenario for scale tests",
        description="Print a repeatable generated scenario as YAML: robots in a column on the "
                    "left edge, targets 1 m to their right moving +x at 0.1 m/s, each robot "
                    "tracking its neighbouring targets, zones drawn from the seed.")
    make.add_argument("--robots", type=_count(1), required=True, metavar="M")
    make.add_argument("--targets", type=_count(1), required=True, metavar="T")
    make.add_argument("--seed", type=_count(0), default=0, metavar="N",
                      help="seed of the zone placement (default 0)")
    make.add_argument("--sensing-zones", type=_count(0), default=3, metavar="P",
                      help="number of sensing zones (default 3)")
    make.add_argument("--comm-zones", type=_count(0), default=2, metavar="Q",
                      help="number of comm zones (default 2)")
    make.set_defaults(func=_cmd_make)


def _cmd_list(args) -> int:
    try:
        rows = shipped_scenarios()
    except ScenarioError as exc:  # a broken shipped file is still bad input, not a crash
        print(exc, file=sys.stderr)
        return 2
    width = max((len(name) for name, _ in rows), default=0)
    for name, description in rows:
        print(f"{name:<{width}}  {description}")
    return 0


def _cmd_show(args) -> int:
    scenario = load_or_exit(args.scenario)
    sys.stdout.write(dump_yaml(scenario_to_dict(scenario)))
    return 0


def _cmd_check(args) -> int:
    status = 0
    for f in args.files:
        try:
            load_scenario(f)
        except ScenarioError as exc:
            print(exc, file=sys.stderr)
            status = 2
        else:
            print(f"ok {f}")
    return status


def _cmd_make(args) -> int:
    data = make_scenario(args.robots, args.targets, args.seed,
                         sensing_zones=args.sensing_zones, comm_zones=args.comm_zones)
    sys.stdout.write(
        f"# rtt scenarios make --robots {args.robots} --targets {args.targets} --seed {args.seed} "
        f"--sensing-zones {args.sensing_zones} --comm-zones {args.comm_zones}\n")
    sys.stdout.write(dump_yaml(data))
    return 0
