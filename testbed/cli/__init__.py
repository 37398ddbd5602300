"""The testbed's command line.

One entry point; its subcommands live in command groups (``episodes``, ``batteries``,
``experiments``, ``predictor``, ``bench``), each with its parsers and commands.

Exit codes: 0 success, 1 the simulation failed, 2 bad input (one message naming the file
and field; nothing written to ``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

from testbed.cli import batteries, bench, episodes, experiments, predictor
from testbed.cli.common import _Parser
from testbed.errors import InputError, SimulationError, report_crashes_to


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="testbed", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for group in (episodes, experiments, batteries, bench, predictor):
        group.add_parsers(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # A SUMO crash prints where it happened (the battery runner isolates such crashes and
    # reports them per episode), on a copy of stderr's descriptor; a stderr without one
    # (captured) has no such report.
    with contextlib.suppress(AttributeError, ValueError, OSError):
        report_crashes_to(os.dup(sys.stderr.fileno()))
    try:
        return int(args.func(args))
    except InputError as exc:
        print(f"testbed: error: {exc}", file=sys.stderr)
        return 2
    except SimulationError as exc:
        print(f"testbed: simulation failed: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
