"""``label`` (run the Supervisor Generator) and ``evaluate sg`` (the paper's Table I)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from graspstate.cli.app import App, Output, add_objects_option, fmt, parse_objects
from graspstate.data.store import Dataset
from graspstate.errors import InputError
from graspstate.supervisor.backends import BACKENDS, make_backend
from graspstate.supervisor.backends.base import Backend, BackendError, base_url_problem


def register(app: App) -> None:
    app.command("label", "label every trial without a human annotation with a supervisor "
                "(few-shot: k human-annotated references per object)", _configure_label,
                _run_label)
    app.command("sg", "Supervisor Generator accuracy vs the human labels: 4-fold CV per "
                "object for k = 0, 1, 2 references (paper Table I)", _configure_eval,
                _run_eval, group="evaluate")


def _backend_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset folder")
    p.add_argument("--backend", choices=BACKENDS, default="heuristic",
                   help="heuristic (offline, from the video's pixels), gemini, or openai "
                        "(any OpenAI-compatible server)")
    add_backend_options(p)
    add_objects_option(p, "only these objects (default: all)", several_tokens=True)
    p.add_argument("--concurrency", type=int, default=1, help="requests in flight")
    p.add_argument("--attempts", type=int, default=3,
                   help="answers tried per trial, each retry told why the last was rejected")
    p.add_argument("--no-cache", action="store_true", help="ignore the response cache")


def add_backend_options(p: argparse.ArgumentParser) -> None:
    """The options that configure a supervisor backend (``--model`` and
    :data:`BACKEND_ONLY`), shared by ``label``, ``evaluate sg`` and ``demo``."""
    p.add_argument("--model", help="model id (gemini: gemini-3.1-pro-preview; openai: gpt-4o)")
    p.add_argument("--base-url", help="API endpoint, e.g. http://127.0.0.1:8000/v1")
    p.add_argument("--api-key", help="API key (default: GEMINI_API_KEY / OPENAI_API_KEY)")
    p.add_argument("--api-version", help="gemini API version (default v1beta)")
    p.add_argument("--upload", choices=("auto", "inline", "files"), default=None,
                   help="gemini: inline video bytes or the Files API (auto by size)")
    p.add_argument("--frame-fps", type=float, help="openai: frames sampled per second")
    p.add_argument("--max-frames", type=int, help="openai: at most this many frames per video")
    p.add_argument("--video-url", action="store_true",
                   help="openai: send each video as one video_url part (vLLM)")
    p.add_argument("--timeout", type=float, help="seconds per HTTP request")
    p.add_argument("--temperature", type=float,
                   help="sampling temperature, 0..2 (default: 0, except the models that want "
                        "their own default: Gemini 3, OpenAI's o-series and gpt-5)")


#: Options that only some backends use; given to another backend they are an error.
BACKEND_ONLY = {"--api-key": ("gemini", "openai"), "--base-url": ("gemini", "openai"),
                "--timeout": ("gemini", "openai"), "--temperature": ("gemini", "openai"),
                "--api-version": ("gemini",),
                "--upload": ("gemini",), "--frame-fps": ("openai",),
                "--max-frames": ("openai",), "--video-url": ("openai",)}


def check_connection_options(args: argparse.Namespace) -> None:
    """``--base-url`` (http(s) with a host) and ``--timeout`` (finite, > 0), before any
    request: the SDKs would otherwise retry each trial and report a bare connection error."""
    if args.base_url is not None:
        problem = base_url_problem(args.base_url)
        if problem is not None:
            raise InputError(problem, field="--base-url", value=args.base_url)
    if args.timeout is not None and not (math.isfinite(args.timeout) and args.timeout > 0):
        raise InputError("must be a number of seconds > 0", field="--timeout",
                         value=args.timeout)


def make_cli_backend(args: argparse.Namespace) -> Backend:
    for option, backends in BACKEND_ONLY.items():
        value = getattr(args, option[2:].replace("-", "_"))
        if value is not None and value is not False and args.backend not in backends:
            raise InputError(f"only for --backend {' or '.join(backends)} (this is "
                             f"--backend {args.backend})", field=option,
                             value=None if option == "--api-key" else value)
    check_connection_options(args)
    opts: dict[str, Any] = {"model": args.model}
    if args.backend in ("gemini", "openai"):
        opts.update(api_key=args.api_key, base_url=args.base_url, timeout_s=args.timeout,
                    temperature=args.temperature)
    if args.backend == "gemini":
        opts.update(api_version=args.api_version, upload=args.upload)
    if args.backend == "openai":
        opts.update(frame_fps=args.frame_fps, max_frames=args.max_frames,
                    video="video_url" if args.video_url else None)
    try:
        return make_backend(args.backend, **opts)
    except (BackendError, ValueError) as exc:
        raise InputError(str(exc), field="--backend", value=args.backend) from exc


# ---------------------------------------------------------------------- label
def _configure_label(p: argparse.ArgumentParser) -> None:
    _backend_args(p)
    p.add_argument("--shots", type=int, default=2,
                   help="human-annotated references per object (default 2)")
    p.add_argument("--references", nargs="+",
                   help="exactly --shots reference trial ids (default: the first "
                        "human-annotated ones)")
    p.add_argument("--relabel", action="store_true",
                   help="also label trials this supervisor already labelled (e.g. with other "
                        "shots): adds a new annotation, never removes one; human-annotated "
                        "trials are still skipped")


def _run_label(args: argparse.Namespace, out: Output) -> int:
    from graspstate.supervisor.runner import label_dataset

    ds = Dataset(args.dataset)
    known = ds.objects()
    objects = parse_objects(args.objects, known=known, default=known, where=ds.root)
    backend = make_cli_backend(args)
    if not args.references:
        for obj in objects:
            humans = sum(any(a.is_human for a in ds.annotations(obj, tid))
                         for tid in ds.trial_ids(obj))
            if humans < args.shots:
                raise InputError(
                    f"object {obj!r} has {humans} human-annotated trial(s), fewer than the "
                    f"references asked for: annotate some with 'graspstate annotate "
                    f"{args.dataset} {obj} TRIAL_ID --t-grasp S --t-deform S --author NAME', "
                    f"or give --shots {humans}", field="--shots", value=args.shots)
    total = sum(len(ds.trial_ids(o)) for o in objects)
    with out.progress(f"labelling with {backend.name}", total) as advance:
        summary = label_dataset(ds, backend, shots=args.shots, objects=objects,
                                concurrency=args.concurrency, use_cache=not args.no_cache,
                                max_attempts=args.attempts, references=args.references,
                                relabel=args.relabel, advance=advance)
    payload = summary.to_json()

    def render(console: Console) -> None:
        table = Table(title=f"supervisor:{summary.backend}:{summary.model} "
                            f"(prompt {summary.prompt_version}, k={summary.shots})")
        for col in ("labelled", "skipped", "failed", "requests", "cache hits", "tokens in/out"):
            table.add_column(col)
        table.add_row(str(summary.labelled), str(summary.skipped), str(len(summary.failures)),
                      str(summary.requests), str(summary.cache_hits),
                      f"{summary.input_tokens}/{summary.output_tokens}")
        console.print(table)
        for reason, n in summary.skip_reasons.items():
            console.print(f"skipped {n}: {reason}", markup=False)
        for f in summary.failures:
            console.print(f"failed {f['object']}/{f['trial_id']}: {f['reason']}")

    out.emit(payload, render)
    return 1 if summary.failures else 0


# ---------------------------------------------------------------- evaluate sg
def _configure_eval(p: argparse.ArgumentParser) -> None:
    _backend_args(p)
    p.add_argument("--shots", default="0,1,2", help="comma-separated k values, each once")
    p.add_argument("--folds", type=int, default=4, help="cross-validation folds per object")


def _run_eval(args: argparse.Namespace, out: Output) -> int:
    from graspstate.evaluation.sg import PAPER_TABLE, evaluate_sg, repeated_k

    try:
        shots = [int(s) for s in args.shots.split(",")]
    except ValueError:
        raise InputError("must be comma-separated integers", field="--shots",
                         value=args.shots) from None
    twice = repeated_k(shots)
    if twice is not None:
        raise InputError(f"k={twice} is given twice (each k is one row of the table)",
                         field="--shots", value=args.shots)
    ds = Dataset(args.dataset)
    known = ds.objects()
    objects = parse_objects(args.objects, known=known, default=known, where=ds.root)
    backend = make_cli_backend(args)
    with out.progress("evaluating", None) as advance:
        result = evaluate_sg(ds, backend, shots=shots, objects=objects,
                             n_folds=args.folds, concurrency=args.concurrency,
                             use_cache=not args.no_cache, max_attempts=args.attempts,
                             advance=advance)

    failed, asked = len(result["failures"]), result["targets"]
    reasons: dict[str, int] = result["failure_reasons"]

    def render(console: Console) -> None:
        table = Table(title=f"SG per-step accuracy and macro F1, supervisor:{result['backend']}:"
                            f"{result['model']}; paper: Gemini 3 Pro, Table I")
        cols = ["object", "k", "accuracy", "F1", "paper acc", "paper F1", "targets/fold"]
        for col in cols + (["failed"] if failed else []):
            table.add_column(col, no_wrap=True)
        rows = [*result["per_object"].items(), ("mean", result["mean"])]
        for obj, per_k in rows:
            for k in shots:
                r = per_k[str(k)]
                paper = PAPER_TABLE.get(obj, {}).get(str(k), {})
                cells = [obj if k == shots[0] else "", str(k), fmt(r["accuracy"]),
                         fmt(r["f1"]), fmt(paper.get("accuracy")), fmt(paper.get("f1")),
                         str(r.get("targets_per_fold", ""))]
                if failed:
                    cells.append(str(r["failed"]) if "failed" in r else "")
                table.add_row(*cells)
        console.print(table)
        console.print(f"requests {result['requests']}, cache hits {result['cache_hits']}, "
                      f"failed labels {failed} of {asked}")
        if failed:
            console.print(_failure_text(failed, asked) + "; reasons:", markup=False)
            for line in _reason_lines(reasons):
                console.print(line, markup=False)

    out.emit(result, render)
    if failed and out.json_mode:  # stdout holds only the JSON object
        out.info(_failure_text(failed, asked) + " (reasons in \"failure_reasons\")")
    return 1 if failed else 0


MAX_REASONS_SHOWN = 5


def _failure_text(failed: int, asked: int) -> str:
    if failed == asked:
        return (f"every label failed ({failed} of {asked}): the accuracy and F1 are not a "
                "measurement of the supervisor; fix the cause and run again")
    return (f"{failed} of {asked} labels failed and count as wrong on every step, so the "
            "accuracy and F1 understate the supervisor")


def _reason_lines(reasons: dict[str, int]) -> list[str]:
    """``  12 × reason`` per distinct reason (most frequent first, at most a few)."""
    items = list(reasons.items())
    lines = [f"  {n} × {reason}" for reason, n in items[:MAX_REASONS_SHOWN]]
    rest = items[MAX_REASONS_SHOWN:]
    if rest:
        lines.append(f"  {sum(n for _, n in rest)} × {len(rest)} other reason(s) (see --json "
                     "\"failures\")")
    return lines
