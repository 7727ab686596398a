"""``graspstate demo``: the whole framework end to end on the simulated rig.

1. simulate the paper's dataset (3 objects x 4 trials, video, physics ground truth);
2. Supervisor Generator evaluation with 0/1/2 references (paper Table I protocol);
3. the field workflow: keep the human labels of two trials per object, let the supervisor
   label the other two (2-shot), and score those labels against the physics;
4. GSP predictability on the human labels (4-fold CV, paper Table III);
5. train the GSP on the field labels (2 human + the supervisor's of the rest, per object);
6. closed-loop grasping and transport on fresh simulated trials (paper Table IV).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rich.table import Table

from graspstate.cli.app import (
    App,
    Output,
    check_output_folder,
    fmt,
    held_and_carried_line,
    seed_value,
)
from graspstate.cli.commands_supervisor import BACKEND_ONLY, add_backend_options, make_cli_backend
from graspstate.errors import InputError, RunError

if TYPE_CHECKING:
    from graspstate.supervisor.backends.base import Backend

ANCHORS_PER_OBJECT = 2
CV_FOLDS = 4
# 4-fold CV of the GSP on every object's trials, and at least one trial per object beyond the
# human anchors for the supervisor to label
MIN_TRIALS = max(CV_FOLDS, ANCHORS_PER_OBJECT + 1)


def register(app: App) -> None:
    app.command("demo", "the whole pipeline on the simulated rig: simulate, label, train, "
                "grasp, and the paper's tables", _configure, _run)


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("demo_out"),
                   help="output folder (default: demo_out; an earlier demo's outputs in it are "
                        "replaced once the new ones are complete)")
    p.add_argument("--seed", type=seed_value, default=0)
    p.add_argument("--trials", type=int, default=4,
                   help=f"simulated trials per object (at least {MIN_TRIALS})")
    p.add_argument("--control-trials", type=int, default=3,
                   help="closed-loop trials per object")
    p.add_argument("--backend", default="heuristic",
                   help="supervisor backend: heuristic (default, offline), gemini, or openai "
                        "(any OpenAI-compatible server)")
    p.add_argument("--params", type=Path, help="GSP hyperparameter file (default: the paper's)")
    add_backend_options(p)


#: ``graspstate label``'s options that configure the supervisor backend, which the demo takes
#: as label does (its dataset, --objects, --concurrency... are label's own).
BACKEND_OPTIONS = ("--model", *BACKEND_ONLY)


#: What a demo writes into --out; a rerun replaces these and leaves anything else alone.
#: demo.json is last: it is written last and moved in last.
DEMO_OUTPUTS = ("dataset", "field", "runs", "gsp_model", "stability.png", "demo.json")
#: Inside --out while a demo runs: its new outputs, moved into --out only once all are
#: written (a staging folder that holds demo.json is complete) ...
STAGING = ".demo-staging"
#: ... and, while they are swapped, the earlier demo's outputs, deleted once the new are in.
REPLACED = ".demo-replaced"


def _is_demo_output(out: Path) -> bool:
    """An empty folder, a finished demo's output (demo.json), or one a demo was writing when
    it was stopped (its staging or replaced folder)."""
    names = {p.name for p in out.iterdir()}
    return not names or bool(names & {"demo.json", STAGING, REPLACED})


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _prepare_out(out: Path) -> tuple[Path, bool]:
    """Check ``--out`` (a folder that is not an earlier demo's output is refused), finish or
    discard what a stopped demo left in it, and make the staging folder the new outputs are
    written to. Returns the staging folder and whether ``--out`` was created here. The
    earlier outputs stay untouched until :func:`_commit`."""
    created = not (out.exists() or out.is_symlink())
    if not created:
        if not out.is_dir():
            raise InputError("exists and is not a folder; choose another --out", file=out)
        if not _is_demo_output(out):
            hint = ""
            if {p.name for p in out.iterdir()} <= set(DEMO_OUTPUTS):
                hint = (" (it holds no demo.json: if an interrupted demo of an older graspstate "
                        "left it, delete it)")
            raise InputError("exists and is not an earlier demo output; choose another --out"
                             + hint, file=out)
    check_output_folder(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    staging = out / STAGING
    if (staging / "demo.json").is_file() and not staging.is_symlink():
        _commit(out, staging)  # a demo stopped while moving its complete outputs in
    _remove(staging)           # a demo stopped before its outputs were complete
    _remove(out / REPLACED)
    staging.mkdir()
    return staging, created


def _commit(out: Path, staging: Path) -> None:
    """Move the complete outputs in ``staging`` into ``out``, each replacing its earlier
    namesake (one rename each: a stop half-way leaves the staging folder holding demo.json,
    which the next run moves in first)."""
    replaced = out / REPLACED
    replaced.mkdir(exist_ok=True)
    for name in DEMO_OUTPUTS:
        new, old = staging / name, out / name
        if not (new.exists() or new.is_symlink()):
            continue  # moved in already by a commit that was stopped
        if old.exists() or old.is_symlink():
            _remove(replaced / name)
            os.replace(old, replaced / name)
        os.replace(new, old)
    _remove(staging)
    _remove(replaced)


def _discard(out: Path, staging: Path, created: bool) -> None:
    """After a failed or interrupted run: its partial outputs go, the earlier ones stay."""
    shutil.rmtree(staging, ignore_errors=True)
    if created:
        with contextlib.suppress(OSError):
            out.rmdir()  # only if nothing else was put in it meanwhile


def run_demo(out: Path, *, seed: int = 0, n_trials: int = 4, control_trials: int = 3,
             backend_name: str = "heuristic", params_path: Path | None = None,
             output: Output | None = None, backend: Backend | None = None) -> dict[str, Any]:
    """Run the demo into ``out``; ``backend`` (built, e.g. by ``make_cli_backend``) is used
    instead of ``make_backend(backend_name)``. The new outputs are written beside the earlier
    ones and replace them only once complete; an error or an interrupt leaves the earlier
    outputs as they were."""
    from graspstate.predictor.params import load_params
    from graspstate.supervisor.backends import make_backend
    from graspstate.supervisor.backends.base import BackendError

    if n_trials < MIN_TRIALS:
        raise InputError(f"the demo needs at least {MIN_TRIALS} trials per object "
                         f"({ANCHORS_PER_OBJECT} human anchors plus supervisor-labelled ones; "
                         f"{CV_FOLDS}-fold CV)", field="--trials", value=n_trials)
    if control_trials < 1:
        raise InputError("must be at least 1", field="--control-trials", value=control_trials)
    if backend is None:
        try:
            backend = make_backend(backend_name)
        except (BackendError, ValueError) as exc:
            raise InputError(str(exc), field="--backend", value=backend_name) from None
    params = load_params(params_path)
    staging, created = _prepare_out(out)
    try:
        report = _run_stages(staging, out, seed=seed, n_trials=n_trials,
                             control_trials=control_trials, backend=backend, params=params,
                             output=output)
    except BaseException:
        _discard(out, staging, created)
        raise
    _commit(out, staging)
    return report


def _run_stages(staging: Path, out: Path, *, seed: int, n_trials: int, control_trials: int,
                backend: Backend, params: dict[str, Any],
                output: Output | None) -> dict[str, Any]:
    """The six stages, writing into ``staging``; the report names the outputs' final paths in
    ``out`` and is written last, as ``staging/demo.json``."""
    from graspstate.data.atomic import atomic_write_json
    from graspstate.data.store import Dataset
    from graspstate.evaluation.gsp import predictability, prepare
    from graspstate.evaluation.sg import evaluate_sg
    from graspstate.evaluation.stability import fit_predictor, run_stability, used_seeds
    from graspstate.sim import PAPER_OBJECTS, simulate_dataset
    from graspstate.supervisor.runner import label_dataset

    info = output.info if output is not None else (lambda m: None)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    info(f"1/6 simulating {len(PAPER_OBJECTS)} objects x {n_trials} trials ...")
    ds = simulate_dataset(staging / "dataset", objects=PAPER_OBJECTS, n_trials=n_trials,
                          seed=seed)
    timings["simulate_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    info(f"2/6 supervisor evaluation ({backend.name}, 0/1/2 references) ...")
    sg = evaluate_sg(ds, backend, shots=(0, 1, 2))
    timings["sg_evaluation_s"] = time.perf_counter() - t0
    check_supervisor_answered(sg, out)

    # 3. Field workflow: two human anchors per object, the supervisor labels the rest.
    t0 = time.perf_counter()
    info("3/6 supervisor labels the unannotated trials (2 references each) ...")
    field = Dataset.create(staging / "field")
    staged = []
    for obj in ds.objects():
        for i, trial in enumerate(ds.trials(obj)):
            keep = i < ANCHORS_PER_OBJECT
            staged.append(replace(trial, annotations=trial.annotations if keep else []))
    field.add_trials(staged)
    summary = label_dataset(field, backend, shots=ANCHORS_PER_OBJECT)
    label_scores = field_label_scores(field)
    timings["label_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    info("4/6 GSP predictability (4-fold CV on the human labels) ...")
    gsp = predictability(prepare({o: list(ds.trials(o)) for o in ds.objects()}), params,
                         n_folds=CV_FOLDS)
    timings["gsp_predictability_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    info(f"5/6 training the GSP on {_training_labels(field)} ...")
    model = fit_predictor(field, field.objects(), params)
    model.save(staging / "gsp_model")
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    info(f"6/6 closed-loop grasping on {control_trials} fresh trials per object ...")
    runs = Dataset.create(staging / "runs")
    stability = run_stability(model, field.objects(), n_trials=control_trials, seed=seed,
                              runs=runs, exclude_seeds=used_seeds(ds),
                              figure=staging / "stability.png")
    timings["control_s"] = time.perf_counter() - t0

    report = {
        "out": str(out), "seed": seed, "backend": backend.name, "model": backend.model,
        "dataset": str(out / "dataset"), "field_dataset": str(out / "field"),
        "runs": str(out / "runs"), "gsp_model": str(out / "gsp_model"),
        "stability_figure": str(out / "stability.png"),
        "sg_evaluation": {"per_object": sg["per_object"], "mean": sg["mean"],
                          "paper": sg["paper"]},
        "field_labels": {"summary": summary.to_json(), "vs_ground_truth": label_scores},
        "gsp_predictability": {o: {m: r[m] for m in ("accuracy", "f1", "iou_appropriate")}
                               | {"paper": r.get("paper")}
                               for o, r in gsp["per_object"].items()},
        "stability": {"trials": stability["trials"], "per_object": stability["per_object"],
                      "overall": stability["overall"]},
        "timings_s": timings,
    }
    atomic_write_json(staging / "demo.json", report)
    return report


def check_supervisor_answered(sg: dict[str, Any], out: Path) -> None:
    """A :class:`RunError` when every label of the SG evaluation failed: the tables and the
    GSP after it would measure nothing of the supervisor. Some failures are reported (as
    wrong labels) and the demo goes on."""
    failed, asked = len(sg["failures"]), sg["targets"]
    if not asked or failed < asked:
        return
    reasons = list(sg["failure_reasons"])
    cause = next((r for r in reasons if not r.startswith("not sent: ")), reasons[0])
    raise RunError(f"every label of the supervisor evaluation failed ({failed} of {asked}), "
                   f"so the demo stops; the cause: {cause}. Earlier outputs in {out}, if "
                   "any, are as they were")


def field_label_scores(field: Any) -> dict[str, dict[str, Any] | None]:
    """Per object, the supervisor's labels of the field dataset's trials that have no human
    annotation, scored against the simulator's physics over their pooled steps (None: no such
    trial). A trial the supervisor could not label counts as wrong on every step, as in the
    SG evaluation (:mod:`graspstate.evaluation.sg`); ``labelled``/``failed`` count them."""
    from graspstate.evaluation.stability import ground_truth_states
    from graspstate.features import trial_states
    from graspstate.metrics import accuracy, failed_as_wrong, iou_appropriate, macro_f1

    out: dict[str, dict[str, Any] | None] = {}
    for obj in field.objects():
        y, p, failed = [], [], 0
        for trial in field.trials(obj):
            if trial.human_annotation is not None:
                continue
            gt = trial.ground_truth
            assert gt is not None, f"{obj}/{trial.trial_id}: a simulated trial has its physics"
            truth = ground_truth_states(trial, gt.get("t_grasp_s"), gt.get("t_deform_s"))
            states = trial_states(trial)
            if states is None:
                failed += 1
                states = np.full(truth.shape, -1, dtype=np.int64)
            y.append(truth)
            p.append(states)
        if not y:
            out[obj] = None
            continue
        t, q = np.concatenate(y), np.concatenate(p)
        out[obj] = {"accuracy": accuracy(t, q),
                    "f1": macro_f1(t, failed_as_wrong(t, q)),
                    "iou_appropriate": iou_appropriate(t, q),
                    "labelled": len(y) - failed, "failed": failed}
    return out


def _training_labels(field: Any) -> str:
    """``"2 human + 2 supervisor labels per object"``, from what the field dataset holds."""
    counts = {}
    for obj in field.objects():
        trials = list(field.trials(obj))
        human = sum(t.human_annotation is not None for t in trials)
        counts[obj] = (human, sum(t.active_annotation is not None for t in trials) - human)
    if len(set(counts.values())) == 1:
        human, machine = next(iter(counts.values()))
        return f"{human} human + {machine} supervisor labels per object"
    return "human + supervisor labels " + ", ".join(
        f"{o} {h} + {m}" for o, (h, m) in counts.items())


def _run(args: argparse.Namespace, out: Output) -> int:
    report = run_demo(args.out, seed=args.seed, n_trials=args.trials,
                      control_trials=args.control_trials, backend_name=args.backend,
                      params_path=args.params, output=out, backend=make_cli_backend(args))
    out.emit(report, lambda c: _render(c, report))
    return 0


def _render(console: Any, r: dict[str, Any]) -> None:
    sg = r["sg_evaluation"]
    t = Table(title=f"Supervisor Generator ({r['backend']}): accuracy / F1 per number of "
              "references (paper in brackets)")
    t.add_column("object")
    for k in ("0", "1", "2"):
        t.add_column(f"{k} refs", justify="right")
    for obj, row in sg["per_object"].items():
        paper = sg["paper"].get(obj, {})
        cells = []
        for k in ("0", "1", "2"):
            pk = paper.get(k)
            ours = f"{fmt(row[k]['accuracy'])} / {fmt(row[k]['f1'])}"
            cells.append(ours + (f" [{fmt(pk['accuracy'])} / {fmt(pk['f1'])}]" if pk else ""))
        t.add_row(obj, *cells)
    console.print(t)
    failed = sum(int(c.get("failed", 0)) for row in sg["per_object"].values()
                 for c in row.values())
    if failed:
        console.print(f"{failed} SG evaluation label{'s' if failed != 1 else ''} failed "
                      "(counted as wrong on every step)")

    t = Table(title="Field labels: 2 human anchors, supervisor labels the rest "
              "(scored against the physics; a failed label counts as wrong)")
    for col in ("object", "labelled", "failed", "accuracy", "F1", "IoU@A"):
        t.add_column(col, justify="right")
    for obj, s in r["field_labels"]["vs_ground_truth"].items():
        if s is None:
            t.add_row(obj, "0", "0", "—", "—", "—")
        else:
            t.add_row(obj, str(s["labelled"]), str(s["failed"]), fmt(s["accuracy"]),
                      fmt(s["f1"]), fmt(s["iou_appropriate"]))
    console.print(t)

    t = Table(title="GSP predictability, 4-fold CV on human labels (paper in brackets)")
    for col in ("object", "accuracy", "F1", "IoU@Appropriate"):
        t.add_column(col, justify="right")
    for obj, s in r["gsp_predictability"].items():
        p = s.get("paper") or {}
        t.add_row(obj, *(f"{fmt(s[m])} [{fmt(p.get(m))}]"
                         for m in ("accuracy", "f1", "iou_appropriate")))
    console.print(t)

    st = r["stability"]
    t = Table(title="Closed-loop stability on fresh simulated trials (paper in brackets)")
    for col in ("object", "accuracy", "F1", "IoU@Appropriate", "held in interval",
                "transport ok"):
        t.add_column(col, justify="right")
    rows = [*st["per_object"].items(), ("all objects", st["overall"])]
    for obj, s in rows:
        p = s.get("paper") or {}
        t.add_row(obj, *(f"{fmt(s[m])} [{fmt(p.get(m))}]"
                         for m in ("accuracy", "f1", "iou_appropriate")),
                  f"{s['in_appropriate_interval']}/{s['trials']}",
                  f"{s['transport_success']}/{s['trials']}")
    console.print(t)
    console.print(held_and_carried_line(st["overall"]))
    t = Table(title="Chosen grip force per closed-loop trial")
    for col in ("object", "trial", "chosen (N)", "in interval", "transport"):
        t.add_column(col, justify="right")
    for x in st["trials"]:
        t.add_row(x["object"], x.get("trial_id", ""), fmt(x["chosen_force_N"], 1),
                  "yes" if x["in_appropriate_interval"] else "no",
                  "ok" if x["transport_success"] else "failed")
    console.print(t)
    console.print(f"outputs in {r['out']}: dataset/, field/, runs/, gsp_model, "
                  f"stability.png, demo.json")
