"""The ``buddydrone`` command line: one entry point, one subcommand per job.

Each subcommand lives beside the code it drives (``mission/cli/mock_autopilot.py`` for the mock
autopilot, ``mission/cli/plan.py`` for route planning, ...).  This module only
dispatches, and it imports a subcommand's module lazily so that ``buddydrone
plan`` never pays for loading MAVSDK or OpenCV, and a broken optional extra
cannot break unrelated commands.

A subcommand module provides two functions::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int: ...

``run`` returns the process exit code.  Errors a user can act on are raised as
:class:`UserError` (or a subclass) and are printed as one line, never as a
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from dataclasses import dataclass


class UserError(Exception):
    """An error caused by the user's input; printed without a traceback.

    ``exit_code`` follows the sysexits convention loosely: 2 for bad usage or
    arguments, 3 for missing or unreadable files, 4 for "no solution" results
    (no path, infeasible request).
    """

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass(frozen=True)
class Subcommand:
    """Where a subcommand's code lives, and its one-line help."""

    name: str
    module: str
    help: str


SUBCOMMANDS: tuple[Subcommand, ...] = (
    Subcommand("simulate", "mission.cli.simulate", "a whole guided walk: OSM route, mock PX4, MAVSDK, MPC follower, camera"),
    Subcommand("sitl", "mission.cli.mock_autopilot", "run the PX4-faithful mock autopilot (MAVLink over UDP)"),
    Subcommand("plan", "mission.cli.plan", "plan a walking route on OpenStreetMap and export it"),
    Subcommand("guide", "mission.cli.guide", "guide a VIP on a real vehicle: route, take-off, follow from behind, cues, land"),
    Subcommand("follow", "mission.cli.follow", "follow a FOLLOW_TARGET sender (phone/QGC) like PX4 Follow-Me, with the MPC follower"),
    Subcommand("perceive", "mission.cli.perceive", "run the local planner on images, video or a camera"),
    Subcommand("calibrate-depth", "mission.cli.calibrate_depth", "fit relative-depth-to-metres calibration from a CSV"),
)


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, Subcommand]]:
    """Build the top-level parser; subcommand arguments are added on demand."""
    parser = argparse.ArgumentParser(
        prog="buddydrone",
        description="buddydrone: a PX4 flight stack that guides a visually impaired pedestrian.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    table = {}
    for entry in SUBCOMMANDS:
        sub.add_parser(entry.name, help=entry.help, add_help=False)
        table[entry.name] = entry
    return parser, table


def _configure_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``buddydrone`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, table = build_parser()
    # Split global options from the subcommand and its own arguments.
    head: list[str] = []
    while argv and argv[0].startswith("-") and argv[0] not in ("-h", "--help"):
        head.append(argv.pop(0))
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in table:
        parser.print_usage(sys.stderr)
        print(f"buddydrone: error: unknown command {name!r} (choose from {', '.join(table)})", file=sys.stderr)
        return 2
    options = parser.parse_args(head)
    entry = table[name]
    module = importlib.import_module(entry.module)
    sub_parser = argparse.ArgumentParser(prog=f"buddydrone {name}", description=entry.help)
    module.add_arguments(sub_parser)
    args = sub_parser.parse_args(rest)
    args.verbose = max(options.verbose, getattr(args, "verbose", 0) or 0)
    _configure_logging(args.verbose)
    try:
        return int(module.run(args) or 0)
    except UserError as exc:
        print(f"buddydrone {name}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"buddydrone {name}: interrupted", file=sys.stderr)
        return 130
