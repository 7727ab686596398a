"""The ``graspstate`` command: parses arguments, calls the modules, prints results.

Errors in the user's input (:class:`graspstate.errors.InputError`) print one line
``error: <file>: <field>=<value>: <reason>`` on stderr and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from graspstate import __version__
from graspstate.cli.app import App, Output, Parser, reject_unknown
from graspstate.errors import FormatVersionError, InputError, RunError

# Each module registers its commands; the order is the order of ``graspstate --help``.
COMMAND_MODULES = (
    "graspstate.cli.commands_demo",
    "graspstate.cli.commands_data",
    "graspstate.cli.commands_sim",
    "graspstate.cli.commands_video",
    "graspstate.cli.commands_supervisor",
    "graspstate.cli.commands_predictor",
    "graspstate.cli.commands_control",
    "graspstate.cli.commands_tune",
    "graspstate.cli.commands_survey",
)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="graspstate",
        description="Human-centric grasp state assessment: label grasp trials with a few human "
                    "annotations and a supervisor, learn the grasp state predictor, and grip "
                    "with the learned force.")
    parser.add_argument("--version", action="version", version=f"graspstate {__version__}")
    app = App(parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(app)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    if extras:  # with the subcommand's usage, not the top-level one
        reject_unknown(getattr(args, "_parser", parser), extras)
    run = getattr(args, "_run", None)
    if run is None:
        parser.print_help()
        return 2
    try:
        return int(run(args, Output(args)) or 0)
    except (InputError, FormatVersionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
