"""The command tree, output and progress helpers shared by every subcommand module.

A subcommand module exposes ``register(app: App)`` and adds its commands with
:meth:`App.command`. A command's function takes the parsed arguments and an
:class:`Output` and returns the exit code.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import sys
from collections.abc import Callable, Collection, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from graspstate.errors import InputError

RunFunc = Callable[[argparse.Namespace, "Output"], int]
ConfigureFunc = Callable[[argparse.ArgumentParser], None]

GROUP_HELP = {
    "import": "import recordings into a dataset",
    "export": "export a dataset to an interchange format",
    "dataset": "inspect a dataset",
    "evaluate": "run the paper's evaluation protocols",
    "survey": "the human survey: participants rate trial videos",
}


class Parser(argparse.ArgumentParser):
    """argparse, with a hint when a list option has swallowed a positional argument."""

    def error(self, message: str) -> NoReturn:
        if message.startswith("the following arguments are required"):
            greedy = [a.option_strings[0] for a in self._actions
                      if a.option_strings and a.nargs == "+"]
            if greedy:
                message += (f" ({', '.join(greedy)} takes every word after it: put the "
                            "positional arguments first, or end the list with --)")
        super().error(message)


class App:
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser
        self._subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
        self._groups: dict[str, Any] = {}

    def command(self, name: str, help: str, configure: ConfigureFunc, run: RunFunc, *,
                group: str | None = None, reports: bool = True) -> None:
        """Add ``graspstate [group] name``; ``reports`` adds ``--json``."""
        if group is None:
            sub = self._subparsers.add_parser(name, help=help, description=help)
        else:
            if group not in self._groups:
                gp = self._subparsers.add_parser(group, help=GROUP_HELP.get(group, group),
                                                 description=GROUP_HELP.get(group, group))
                self._groups[group] = gp.add_subparsers(dest="subcommand", metavar="SUBCOMMAND",
                                                        required=True)
            sub = self._groups[group].add_parser(name, help=help, description=help)
        configure(sub)
        if reports:
            sub.add_argument("--json", action="store_true",
                             help="print exactly one JSON object on stdout")
        sub.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
        sub.set_defaults(_run=run, _parser=sub)


def reject_unknown(parser: argparse.ArgumentParser, extras: Sequence[str]) -> None:
    """Exit 2 with the subcommand's own usage for arguments it does not know.

    argparse reports them from the top-level parser (``usage: graspstate [-h] ... COMMAND``),
    which does not show the options the user was looking for; an option close to a known one
    is named (``--comanded-ramp``: did you mean ``--commanded-ramp``?).
    """
    import difflib

    known = [o for a in parser._actions for o in a.option_strings if o.startswith("--")]
    hints = []
    for arg in extras:
        if arg.startswith("--"):
            name = arg.split("=", 1)[0]
            if name in known:  # a known option after "--", which ends the options
                hints.append(f"{name} comes after --, which ends the options: put it before")
                continue
            close = difflib.get_close_matches(name, known, n=1, cutoff=0.7)
            if close:
                hints.append(f"{name}: did you mean {close[0]}?")
    message = "unrecognized arguments: " + " ".join(extras)
    if hints:
        message += " (" + "; ".join(hints) + ")"
    parser.error(message)


def check_output_file(path: Path | None, option: str, what: str = "file") -> None:
    """An output file given to ``option``: not a folder, and no part of its folder path is a
    file (checked before any work, so a long run does not fail at its last write)."""
    if path is None:
        return
    if path.is_dir():
        raise InputError(f"is a folder; give the {what} to write", file=path, field=option)
    _check_parents(path, option, what)


def check_output_folder(path: Path | None, option: str, what: str = "folder") -> None:
    """An output folder given to ``option``: not an existing file, and no part of its path
    is a file."""
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise InputError(f"exists and is not a folder; give a {what} path", file=path,
                         field=option)
    _check_parents(path, option, what)


def _check_parents(path: Path, option: str, what: str) -> None:
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"is not a folder, so the {what} cannot be written under it",
                                 file=parent, field=option, value=str(path))
            return


def seed_value(text: str) -> int:
    """argparse type of a ``--seed``: an integer >= 0 (numpy's seeds are)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def add_objects_option(p: argparse.ArgumentParser, help: str, *,
                       flags: Sequence[str] = ("--objects",), required: bool = False,
                       several_tokens: bool = False) -> None:
    """``--objects``: one token of comma-separated names (``a,b``, ``"a, b"``), so it never
    swallows the positionals after it (``features --objects a DS``).

    ``several_tokens`` keeps the commands that always took ``--objects a b`` (``nargs="+"``);
    each token may still hold commas. Parse the value with :func:`parse_objects`.
    """
    if several_tokens:
        p.add_argument(*flags, dest="objects", nargs="+", metavar="OBJECT", required=required,
                       help=f"{help}; names separated by spaces or commas")
    else:
        p.add_argument(*flags, dest="objects", metavar="OBJECTS", required=required,
                       help=f"{help}; comma-separated names in one argument (a,b)")


def parse_objects(values: Sequence[str] | str | None, *, known: Collection[str] | None = None,
                  default: Sequence[str] | None = None, option: str = "--objects",
                  where: str | Path | None = None) -> list[str]:
    """The object names of an :func:`add_objects_option` value (``default`` when not given).

    Each value may hold several names separated by commas or spaces. No names, a name given
    twice, or a name not in ``known`` (when given; ``where`` is the dataset they come from) is an
    :class:`InputError` naming ``option`` and the value.
    """
    if values is None:
        return list(default or ())
    if isinstance(values, str):
        values = [values]
    text = " ".join(values)
    names = [n for v in values for n in re.split(r"[,\s]+", v) if n]
    if not names:
        raise InputError("needs at least one object name", field=option, value=text)
    for i, name in enumerate(names):
        if name in names[:i]:
            raise InputError("an object is named twice", field=option, value=name)
        if known is not None and name not in known:
            reason = "no such object in the dataset" if where is not None else "unknown object"
            raise InputError(f"{reason} (known: {', '.join(known) or 'none'})", file=where,
                             field=option, value=name)
    return names


PIPED_WIDTH = 132


def _file_width(stream: Any) -> int | None:
    """Table width when ``stream`` is not a terminal and ``COLUMNS`` is unset (a log, a pipe).

    Rich falls back to 80 columns there, which cuts the stability and predictability tables'
    headers to "excessiv…"; a terminal (or an explicit ``COLUMNS``) keeps its own width.
    """
    isatty = getattr(stream, "isatty", None)
    if (isatty is not None and isatty()) or os.environ.get("COLUMNS"):
        return None
    return PIPED_WIDTH


class Output:
    """Where a command's results go: a JSON object, or tables for a person."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.json_mode = bool(getattr(args, "json", False))
        self.quiet = bool(getattr(args, "quiet", False))
        self.console = Console(file=sys.stdout, highlight=False, soft_wrap=True,
                               width=_file_width(sys.stdout))
        self.err = Console(file=sys.stderr, highlight=False, soft_wrap=True,
                           width=_file_width(sys.stderr))

    def emit(self, payload: dict[str, Any],
             render: Callable[[Console], None] | None = None) -> None:
        """``--json``: the payload as one JSON object; otherwise ``render`` (or the JSON)."""
        if self.json_mode or render is None:
            sys.stdout.write(json.dumps(_jsonable(payload), indent=None if self.json_mode else 2)
                             + "\n")
            sys.stdout.flush()
        else:
            render(self.console)

    def info(self, message: str) -> None:
        """A human note on stderr (never stdout, which may carry JSON)."""
        if not self.quiet:
            self.err.print(message)

    @contextlib.contextmanager
    def progress(self, description: str, total: int | None) -> Iterator[Callable[[int], None]]:
        """A progress bar on stderr when it is a TTY and ``--quiet`` is off; yields advance()."""
        if self.quiet or not sys.stderr.isatty():
            yield lambda n=1: None
            return
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=self.err, transient=True) as bar:
            task = bar.add_task(description, total=total)
            yield lambda n=1: bar.advance(task, n)


def _jsonable(obj: Any) -> Any:
    """Make numpy scalars/arrays and non-finite floats JSON-safe (NaN -> null)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def fmt(value: float | None, digits: int = 2) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) \
        else f"{value:.{digits}f}"


def held_and_carried_line(overall: dict[str, Any]) -> str:
    """``held and carried k of n (Wilson 95 % interval a–b of the success rate)``, over the
    trials with a transport record (the others are named)."""
    n = overall.get("held_and_carried_of", overall["trials"])
    missing = overall["trials"] - n
    if overall["held_and_carried"] is None:
        return (f"held in the appropriate interval: {overall['in_appropriate_interval']} of "
                f"{overall['trials']}; carried: no transport recorded (on a real robot the "
                "motion is your code)")
    lo, hi = overall["held_and_carried_ci95"]
    line = (f"held in the appropriate interval and carried: {overall['held_and_carried']} of "
            f"{n} (Wilson 95 % interval of the rate {lo:.2f}–{hi:.2f})")
    return line + (f"; {missing} run(s) without a transport record left out" if missing
                   else "")
