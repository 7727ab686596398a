"""The Optuna study behind ``graspstate tune``: W worker processes on one shared study.

One trial = one hyperparameter set scored by the predictability protocol, fold by fold. After
fold k the trial reports the pooled RMSE of folds 0..k (``trial.report(rmse, step=k)``) and the
median pruner stops it when that is worse than the median of earlier trials at the same fold
(after ``PRUNER_STARTUP_TRIALS`` finished trials), so poor sets cost one fold instead of four.

The sampler is TPE, seeded: worker ``i`` of a run with seed ``S`` draws from
``SeedSequence([S, i, n0])`` where ``n0`` is the number of trials the study held when the
worker started, so the workers of one run explore different points, a rerun of a fresh
study with the same seed and one worker repeats itself exactly, and a worker that joins an
existing study does not replay the random start-up points of the first ones. With several
workers, TPE's *constant liar* treats running trials as bad so workers do not crowd one spot.

The trial budget ``N`` is for the study, not per worker: each worker, under the storage's
claim lock, counts the study's complete, pruned and running trials and asks for a new trial
only while there are fewer than N. A failed trial (an exception) is recorded as FAIL, is not
counted, and stops the worker with the error. A trial whose worker died is failed too: on
PostgreSQL by heartbeat, on a journal by :func:`fail_orphaned_trials`.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import os
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import optuna
from optuna.storages import BaseStorage
from optuna.trial import TrialState
from threadpoolctl import threadpool_limits

from graspstate.errors import InputError
from graspstate.predictor.params import PRE_KEY_DEFAULTS
from graspstate.tuning.space import SEARCHED_KEYS, params_from_trial, space_to_json, suggest_params
from graspstate.tuning.storage import StudyStorage, open_storage

COUNTED_STATES = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)
FINISHED_STATES = (TrialState.COMPLETE, TrialState.PRUNED)
TPE_STARTUP_TRIALS = 10
PRUNER_STARTUP_TRIALS = 5
STOP_GRACE_S = 10.0
STUDY_FORMAT = "graspstate-tune/1"
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "NUMBA_NUM_THREADS")


class FoldedObjective(Protocol):
    """An objective evaluated one cross-validation fold at a time.

    ``fold_errors(params, k)`` returns ``(sum of squared errors, number of errors)`` of fold k;
    the objective value is ``sqrt(sum_k sse_k / sum_k n_k)``, pooled over all folds.
    """

    n_folds: int

    def fold_errors(self, params: Mapping[str, Any], fold: int) -> tuple[float, int]: ...


ObjectiveFactory = Callable[[Path], FoldedObjective]


def pooled_rmse(errors: Sequence[tuple[float, int]]) -> float:
    """``sqrt(sum sse / sum n)`` over the given folds."""
    sse = sum(e for e, _ in errors)
    n = sum(c for _, c in errors)
    if n == 0:
        raise ValueError("no prediction to score")
    return math.sqrt(sse / n)


def full_rmse(objective: FoldedObjective, params: Mapping[str, Any]) -> float:
    """The objective over every fold, without pruning (used for the paper's set)."""
    return pooled_rmse([objective.fold_errors(params, k) for k in range(objective.n_folds)])


def evaluate_trial(trial: optuna.trial.Trial, objective: FoldedObjective,
                   base_params: Mapping[str, Any]) -> float:
    """Suggest a set, score it fold by fold with pruning; raises ``TrialPruned``."""
    params = suggest_params(trial, base_params)
    errors: list[tuple[float, int]] = []
    for k in range(objective.n_folds):
        errors.append(objective.fold_errors(params, k))
        rmse = pooled_rmse(errors)
        if not math.isfinite(rmse):
            # A diverging set (e.g. a huge input gain with no regularisation) is a bad set,
            # not a broken run: report it as infinitely bad so TPE learns to avoid it.
            return math.inf
        if k < objective.n_folds - 1:
            trial.report(rmse, step=k)
            if trial.should_prune():
                raise optuna.TrialPruned(f"fold {k}: pooled RMSE {rmse:.4f}")
    return rmse


def make_sampler(seed: int, worker_index: int, n_existing: int,
                 parallel: bool) -> optuna.samplers.TPESampler:
    entropy = np.random.SeedSequence([int(seed), int(worker_index), int(n_existing)])
    sampler_seed = int(entropy.generate_state(1, dtype=np.uint32)[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(seed=sampler_seed, n_startup_trials=TPE_STARTUP_TRIALS,
                                          constant_liar=parallel)


def make_pruner() -> optuna.pruners.BasePruner:
    return optuna.pruners.MedianPruner(n_startup_trials=PRUNER_STARTUP_TRIALS, n_warmup_steps=0)


def count_trials(study: optuna.Study,
                 states: Sequence[TrialState] = COUNTED_STATES) -> int:
    return len(study.get_trials(deepcopy=False, states=tuple(states)))


@dataclass(frozen=True)
class WorkerConfig:
    """Everything a worker process needs (picklable: it crosses the spawn boundary)."""

    storage: str
    study_name: str
    dataset: str
    n_trials: int
    base_params: dict[str, Any]
    seed: int
    worker_index: int
    parallel: bool
    objective_factory: str = "graspstate.tuning.objective:build_objective"


def _resolve_factory(dotted: str) -> ObjectiveFactory:
    import importlib

    module_name, _, attr = dotted.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def run_worker(config: WorkerConfig) -> int:
    """Run trials on the study until it holds ``n_trials``; returns how many this worker ran."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    objective = _resolve_factory(config.objective_factory)(Path(config.dataset))
    store = open_storage(config.storage)
    try:
        study = optuna.load_study(study_name=config.study_name, storage=store.storage)
        study.sampler = make_sampler(config.seed, config.worker_index,
                                     len(study.get_trials(deepcopy=False)), config.parallel)
        study.pruner = make_pruner()
        ran = 0
        while True:
            if _STOP.is_set():  # a spawned worker asked to stop: after its trial, not in it
                return ran
            trial = _claim_trial(store, study, config.n_trials)
            if trial is None:
                return ran
            state, value = TrialState.FAIL, None  # unless it ends normally (e.g. Ctrl-C)
            try:
                with store.heartbeat(trial):
                    try:
                        value = evaluate_trial(trial, objective, config.base_params)
                        state = TrialState.COMPLETE
                    except optuna.TrialPruned:
                        state = TrialState.PRUNED
            finally:
                _tell(study, trial, state, value)
            ran += 1
    finally:
        store.close()


def _tell(study: optuna.Study, trial: optuna.trial.Trial, state: TrialState,
          value: float | None) -> None:
    try:
        if state == TrialState.COMPLETE:
            study.tell(trial, value)
        else:
            study.tell(trial, state=state)
    except (ValueError, optuna.exceptions.UpdateFinishedTrialError):
        # Another worker took this trial for orphaned (see fail_orphaned_trials) or stale and
        # failed it; its slot has been given away, so the result is dropped, not the worker.
        frozen = study.get_trials(deepcopy=False)[trial.number]
        if not frozen.state.is_finished():
            raise


def worker_label() -> str:
    """``host:pid`` of this process, stored on each trial it runs (user attr ``worker``)."""
    return f"{os.uname().nodename}:{os.getpid()}"


def _claim_trial(store: StudyStorage, study: optuna.Study,
                 n_trials: int) -> optuna.trial.Trial | None:
    with store.claim_lock(study.study_name):
        if store.is_postgres:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                optuna.storages.fail_stale_trials(study)
        else:
            fail_orphaned_trials(study, store.storage)
        if count_trials(study) >= n_trials:
            return None
        with warnings.catch_warnings():  # we beat the heart ourselves (StudyStorage.heartbeat)
            warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed")
            trial = study.ask()
        try:
            trial.set_user_attr("worker", worker_label())
        except BaseException:
            study.tell(trial, state=TrialState.FAIL)
            raise
        return trial


def fail_orphaned_trials(study: optuna.Study, storage: BaseStorage) -> list[int]:
    """Mark FAIL the RUNNING trials of a journal study whose worker process is gone.

    A journal has no heartbeats. But every worker asks for a trial and labels it ``host:pid``
    under the claim lock, so, seen under that lock, a RUNNING trial with no label lost its
    worker between the two, and one labelled with this host and a pid that no longer exists
    lost it later (killed, crashed, machine rebooted). Trials of other hosts are left alone.
    Returns the numbers of the trials failed, so a killed worker never blocks the budget.
    """
    host = os.uname().nodename
    failed = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        label = t.user_attrs.get("worker")
        if label is not None:
            worker_host, _, pid = str(label).rpartition(":")
            if worker_host != host or not pid.isdigit() or _pid_alive(int(pid)):
                continue
        try:
            storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL)
        except optuna.exceptions.UpdateFinishedTrialError:
            continue
        failed.append(t.number)
    return failed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


#: set in a spawned worker by SIGINT or SIGTERM: it finishes and records its trial, then stops
_STOP = threading.Event()


def _request_stop(signum: int, frame: Any) -> None:
    _STOP.set()


def _worker_main(config: WorkerConfig) -> None:
    """A spawned worker. SIGINT (a terminal's Ctrl-C reaches every process of the group, and
    the parent forwards its own) and SIGTERM make it stop after the trial it is running, once
    that trial is recorded: an interrupt inside the journal write had left trials RUNNING and
    printed a traceback per worker. The parent kills a worker that does not stop in time."""
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)
    run_worker(config)


def _sigterm_as_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM (``timeout``, SLURM, systemd) raises KeyboardInterrupt here while the block
    runs, so a stopped tune takes its Ctrl-C path: the workers are stopped, not orphaned to
    go on filling the study. A no-op off the main thread (signals cannot be set there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@dataclass(frozen=True)
class TuneRequest:
    dataset: Path
    n_trials: int
    storage: str
    study_name: str
    seed: int
    workers: int
    base_params: dict[str, Any]
    objective_factory: str = "graspstate.tuning.objective:build_objective"


def fixed_params(base_params: Mapping[str, Any]) -> dict[str, Any]:
    """The unsearched keys a study records; an optional key at the value that studies made
    before it existed implied (``PRE_KEY_DEFAULTS``) is not recorded, so such a study is
    still joined by a run that does the same, and by no other."""
    return {k: v for k, v in base_params.items() if k not in SEARCHED_KEYS
            and not (k in PRE_KEY_DEFAULTS and v == PRE_KEY_DEFAULTS[k])}


def prepare_study(request: TuneRequest, fingerprint: Mapping[str, Any]) -> optuna.Study:
    """Create the study, or join it after checking it searches the same data and space.

    Under the claim lock, so that of two runs starting one new study at once on different
    data the second sees the first's record and is refused (not both record and tune)."""
    store = open_storage(request.storage)
    try:
        with store.claim_lock(request.study_name):
            study = optuna.create_study(storage=store.storage, study_name=request.study_name,
                                        direction="minimize", load_if_exists=True)
            attrs = study.user_attrs
            expected = {"format": STUDY_FORMAT, "data": dict(fingerprint),
                        "space": space_to_json(), "fixed": fixed_params(request.base_params)}
            if "format" not in attrs:
                # "format" last: a run stopped half way leaves a study that is still new
                for key in ("data", "space", "fixed", "format"):
                    study.set_user_attr(key, expected[key])
            else:
                for key, value in expected.items():
                    theirs, ours = _normalise(attrs.get(key)), _normalise(value)
                    if theirs != ours:
                        raise InputError(
                            f"study {request.study_name!r} on this storage was made "
                            f"{STUDY_PARTS[key]} ({_first_difference(theirs, ours)}); use "
                            "another --study name", field="--study", value=request.study_name)
                if not store.is_postgres:  # dead workers' trials: not counted as running
                    fail_orphaned_trials(study, store.storage)
        return study
    finally:
        store.close()


#: what each recorded part of a study is, for the refusal to join one that differs
STUDY_PARTS = {"format": "by another study format", "data": "on other data",
               "space": "with another search space",
               "fixed": "with other unsearched parameters"}


_ABSENT = object()


def _first_difference(theirs: Any, ours: Any, path: str = "") -> str:
    """``key: the study's X, this run's Y`` for the first place two JSON values differ."""
    if isinstance(theirs, dict) and isinstance(ours, dict):
        for key in sorted(set(theirs) | set(ours)):
            a, b = theirs.get(key, _ABSENT), ours.get(key, _ABSENT)
            if a != b:
                return _first_difference(a, b, f"{path}.{key}" if path else str(key))

    def show(v: Any) -> str:
        text = "none" if v is _ABSENT else json.dumps(v)
        return text if len(text) <= 80 else text[:77] + "..."

    return f"{path or 'value'}: the study's {show(theirs)}, this run's {show(ours)}"


def _normalise(obj: Any) -> Any:
    return json.loads(json.dumps(obj, sort_keys=True, default=str))


def run_workers(request: TuneRequest, on_poll: Callable[[int], None] | None = None,
                poll_s: float = 0.5) -> list[int]:
    """Run ``request.workers`` workers on the study; returns each worker's exit code.

    One worker runs in this process, with BLAS limited to one thread while it runs; more run
    as spawned processes (``spawn``, so they share no state with this one) with one
    BLAS/numba thread each, since they already fill the cores.
    ``on_poll(n_finished)`` is called while waiting, for a progress bar.
    """
    configs = [WorkerConfig(storage=request.storage, study_name=request.study_name,
                            dataset=str(request.dataset), n_trials=request.n_trials,
                            base_params=dict(request.base_params), seed=request.seed,
                            worker_index=i, parallel=request.workers > 1,
                            objective_factory=request.objective_factory)
               for i in range(request.workers)]
    if request.workers == 1:
        # the objective's matrices are small (N x 628): BLAS threads only add spin-waiting,
        # which on a busy 2-core machine made 60 trials take 20 s instead of 1 s
        with threadpool_limits(limits=1, user_api="blas"), sigterm_interrupts():
            run_worker(configs[0])
        return [0]
    ctx = multiprocessing.get_context("spawn")
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    for k in THREAD_ENV:
        os.environ.setdefault(k, "1")
    try:
        procs = [ctx.Process(target=_worker_main, args=(c,), name=f"tune-worker-{c.worker_index}")
                 for c in configs]
        for p in procs:
            p.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    store = open_storage(request.storage) if on_poll is not None else None
    try:
        with sigterm_interrupts():
            while any(p.is_alive() for p in procs):
                for p in procs:
                    p.join(timeout=poll_s / len(procs))
                if store is not None and on_poll is not None:
                    study = optuna.load_study(study_name=request.study_name,
                                              storage=store.storage)
                    on_poll(count_trials(study, FINISHED_STATES))
    except BaseException:
        # Ctrl-C or SIGTERM: ask each worker to stop after its running trial (it may have
        # seen the terminal's SIGINT already; send it for the case only this process got
        # one), then kill whoever still runs.
        for p in procs:
            if p.is_alive() and p.pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S
        for p in procs:
            p.join(timeout=max(0.0, deadline - time.monotonic()))
        for p in procs:
            if p.is_alive():
                p.kill()  # its trial, left RUNNING, is failed as orphaned by the next run
            p.join()
        raise
    finally:
        if store is not None:
            store.close()
    return [int(p.exitcode or 0) for p in procs]


@dataclass(frozen=True)
class StudySummary:
    n_trials: int
    n_complete: int
    n_pruned: int
    n_failed: int
    n_running: int
    best_rmse: float | None
    best_trial: int | None
    best_params: dict[str, Any] | None
    history: list[dict[str, Any]]


def summarize(storage: str, study_name: str, base_params: Mapping[str, Any]) -> StudySummary:
    """Counts, the best complete trial and every trial's value, read back from the storage."""
    store = open_storage(storage)
    try:
        study = optuna.load_study(study_name=study_name, storage=store.storage)
        trials = study.get_trials(deepcopy=False)
    finally:
        store.close()
    complete = [t for t in trials if t.state == TrialState.COMPLETE and t.value is not None
                and math.isfinite(t.value)]
    best = min(complete, key=lambda t: (t.value, t.number)) if complete else None
    history = []
    for t in sorted(trials, key=lambda t: t.number):
        last = None
        if t.intermediate_values:
            last = t.intermediate_values[max(t.intermediate_values)]
        history.append({"number": t.number, "state": t.state.name.lower(),
                        "value": t.value, "last_reported": last,
                        "folds_scored": (len(t.intermediate_values) + 1
                                         if t.state == TrialState.COMPLETE
                                         else len(t.intermediate_values))})
    states = [t.state for t in trials]
    return StudySummary(
        n_trials=sum(s in FINISHED_STATES for s in states),
        n_complete=states.count(TrialState.COMPLETE),
        n_pruned=states.count(TrialState.PRUNED),
        n_failed=states.count(TrialState.FAIL),
        n_running=states.count(TrialState.RUNNING),
        best_rmse=None if best is None else float(best.value),
        best_trial=None if best is None else best.number,
        best_params=None if best is None else params_from_trial(best.params, base_params),
        history=history)


