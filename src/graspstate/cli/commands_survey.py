"""``survey serve`` and ``survey report``: the paper's human evaluation (§IV-C-4)."""

from __future__ import annotations

import argparse
import csv
import io
import socket
from pathlib import Path

from rich.console import Console
from rich.table import Table

from graspstate.cli.app import App, Output, check_output_file, seed_value
from graspstate.errors import InputError

#: Columns of ``survey report --ratings-csv``.
RATINGS_COLUMNS = ("participant", "object", "trial_id", "state", "state_name", "submitted_at")


def register(app: App) -> None:
    app.command("serve", "serve the questionnaire: trial videos, each rated sliding / "
                "appropriate / excessive", _configure_serve, _run_serve, group="survey",
                reports=False)
    app.command("report", "tally the survey answers per trial (and draw the bar chart)",
                _configure_report, _run_report, group="survey")


def _configure_serve(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path,
                   help="dataset whose trials' camera videos are rated (e.g. the --runs of "
                        "evaluate stability --camera)")
    p.add_argument("--db", required=True, help="SQLite file or SQLAlchemy URL for the answers "
                   "(created if missing; one database is one survey)")
    p.add_argument("--trials", help="comma-separated object or object/trial_id "
                   "(default: every trial with a camera video)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 "
                        "for participants on other machines)")
    p.add_argument("--port", type=_port, default=8000, help="TCP port (default 8000)")
    p.add_argument("--seed", type=seed_value, default=0,
                   help="seed of the per-page trial order (default 0)")


def survey_url(host: str, port: int) -> str:
    """The address to give participants: a wildcard host (``0.0.0.0``, ``::``) is not one,
    so this machine's name stands in for it; an IPv6 literal is bracketed."""
    if host in ("0.0.0.0", "::", ""):
        return (f"http://{socket.gethostname()}:{port}/ (listening on every interface of "
                "this machine)")
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


def _check_bindable(host: str, port: int) -> None:
    """InputError when ``host:port`` cannot be listened on (port in use, unknown host);
    uvicorn would print its own message and exit 3 after the app was built."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise InputError(f"cannot resolve: {exc.strerror}", field="--host", value=host) from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn binds
        try:
            sock.bind(addr)
        except OSError as exc:
            raise InputError(f"cannot listen on {host}:{port}: {exc.strerror}",
                             field="--port", value=port) from None


def _port(text: str) -> int:
    """argparse type of ``--port``: 1..65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer 1..65535, got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be 1..65535, got {value}")
    return value


def _run_serve(args: argparse.Namespace, out: Output) -> int:
    import uvicorn

    from graspstate.web.survey_app import create_app

    _check_bindable(args.host, args.port)  # before the database is created or touched
    app = create_app(args.dataset, args.db, args.trials.split(",") if args.trials else None,
                     seed=args.seed)
    out.info(f"survey at {survey_url(args.host, args.port)} (Ctrl-C to stop)")
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning")
    return 0


def _configure_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", required=True,
                   help="the survey's SQLite file or SQLAlchemy URL (must exist)")
    p.add_argument("--png", type=Path, help="write the stacked bar chart here")
    p.add_argument("--ratings-csv", type=Path,
                   help="write every counted answer here, one row per participant and trial "
                        "(participant,object,trial_id,state,state_name,submitted_at)")


def _run_report(args: argparse.Namespace, out: Output) -> int:
    from graspstate.data.atomic import atomic_write_bytes
    from graspstate.web.survey_store import open_db, survey_ratings, survey_results

    for option, path in (("--png", args.png), ("--ratings-csv", args.ratings_csv)):
        check_output_file(path, option)
    engine = open_db(args.db, create=False)
    results = survey_results(engine)
    if args.ratings_csv is not None:
        rows = survey_ratings(engine)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=RATINGS_COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_bytes(args.ratings_csv, buf.getvalue().encode("utf-8"))
        results["ratings_csv"] = str(args.ratings_csv)
    if args.png and not results["trials"]:  # a blank chart with made-up axes
        raise InputError("the survey has no answers yet: nothing to plot", file=args.db,
                         field="--png", value=str(args.png))
    if args.png:
        from graspstate.web.survey_figure import plot_survey

        results["png"] = str(plot_survey(results, args.png))

    def render(console: Console) -> None:
        if not results["trials"]:
            console.print("survey: no answers yet (0 participants)")
            return
        table = Table(title=f"survey: {results['participants']} participants")
        for col in ("object", "trial", "sliding", "appropriate", "excessive", "appropriate %"):
            table.add_column(col, justify="right")
        for t in results["trials"]:
            c = t["counts"]
            share = t["appropriate_share"]
            table.add_row(t["object"], t["trial_id"], str(c["sliding"]), str(c["appropriate"]),
                          str(c["excessive"]), "—" if share is None else f"{100 * share:.1f}")
        console.print(table)
        console.print(f"trials rated appropriate by more than 90%: "
                      f"{results['trials_over_90pct_appropriate']} of {len(results['trials'])}")
        if results.get("repeat_submissions"):
            console.print(f"{results['repeat_submissions']} repeated submission(s) from an "
                          f"older graspstate ({', '.join(results['repeat_names'])}): "
                          f"{results['counting']}")

    out.emit(results, render)
    return 0
