"""The same two-worker study on a real PostgreSQL server (started by .ci/postgres.sh)."""

from __future__ import annotations

import uuid

import optuna
import pytest

from graspstate.tuning.storage import describe, open_storage
from graspstate.tuning.study import TuneRequest, prepare_study, run_workers, summarize

from .conftest import BASE_PARAMS, FAKE_FACTORY
from .test_study_storage import check_study

pytestmark = pytest.mark.postgres


def test_two_workers_on_postgres(tmp_path, postgres_url):
    study = f"test-{uuid.uuid4().hex[:12]}"
    (tmp_path / "expect_workers").write_text("2")
    request = TuneRequest(dataset=tmp_path, n_trials=16, storage=postgres_url, study_name=study,
                          seed=0, workers=2, base_params=dict(BASE_PARAMS),
                          objective_factory=FAKE_FACTORY)
    prepare_study(request, {"objects": ["a"]})
    try:
        assert run_workers(request) == [0, 0]
        check_study(postgres_url, study, 16, 2)
        summary = summarize(postgres_url, study, BASE_PARAMS)
        assert summary.n_trials == 16 and summary.best_rmse is not None
    finally:
        store = open_storage(postgres_url)
        optuna.delete_study(study_name=study, storage=store.storage)
        store.close()


def test_password_is_hidden_in_descriptions(postgres_url):
    shown = describe(postgres_url)
    assert "***" in shown and "127.0.0.1" in shown
    password = postgres_url.split("://", 1)[1].split("@", 1)[0].split(":", 1)[1]
    assert password not in shown
