"""The survey's counting and its refusals at their edges: shares over the trial's own
respondents, the "more than 90 %" count, answers outside 0..2 or outside the survey, name
lengths, and which spelling and which submission of a repeated name count."""

import sqlite3

import numpy as np
import pytest
from fastapi.testclient import TestClient

from graspstate.data.camera import write_mp4
from graspstate.data.store import Dataset
from graspstate.errors import InputError
from graspstate.web.survey_app import create_app
from graspstate.web.survey_store import (
    NAME_MAX,
    open_db,
    record_submission,
    survey_ratings,
    survey_results,
)

T1, T2 = ("cup", "t1"), ("cup", "t2")
BOTH = {T1, T2}


def _old_db(path, submissions):
    """A database of an older graspstate (no ``name_key``, no trial list): ``(name,
    created_at or None, {"obj/tid": state})`` rows, which could repeat a name or answer only
    some trials."""
    con = sqlite3.connect(path)
    with con:
        con.executescript("""
            CREATE TABLE participant (id INTEGER PRIMARY KEY, name VARCHAR(200),
                                      created_at DATETIME);
            CREATE TABLE rating (id INTEGER PRIMARY KEY, participant_id INTEGER,
                                 object VARCHAR(128), trial_id VARCHAR(128), state INTEGER,
                                 UNIQUE (participant_id, object, trial_id));""")
        for pid, (name, created, answers) in enumerate(submissions, 1):
            con.execute("INSERT INTO participant VALUES (?, ?, ?)", (pid, name, created))
            for key, state in answers.items():
                obj, tid = key.split("/")
                con.execute("INSERT INTO rating (participant_id, object, trial_id, state) "
                            "VALUES (?, ?, ?, ?)", (pid, obj, tid, state))
    con.close()
    return path


def _by_trial(results):
    return {(t["object"], t["trial_id"]): t for t in results["trials"]}


def test_the_appropriate_share_is_over_the_trials_own_respondents(tmp_path):
    db = _old_db(tmp_path / "old.sqlite", [
        ("ann", "2025-01-01 10:00:00", {"cup/t1": 1, "cup/t2": 1}),
        ("ben", "2025-01-01 10:05:00", {"cup/t1": 0}),          # never rated t2
        ("cy", "2025-01-01 10:09:00", {"cup/t1": 1}),
    ])
    results = survey_results(open_db(db, create=False))
    trials = _by_trial(results)
    assert results["participants"] == 3
    assert trials[T1]["responses"] == 3 and trials[T1]["appropriate_share"] == pytest.approx(2 / 3)
    assert trials[T2]["responses"] == 1 and trials[T2]["appropriate_share"] == 1.0  # not 1/3
    assert results["trials_over_90pct_appropriate"] == 1


def test_exactly_90_percent_is_not_more_than_90_percent(tmp_path):
    engine = open_db(tmp_path / "s.sqlite")
    for i in range(10):  # t1: 9 of 10 appropriate (90 %), t2: all 10
        record_submission(engine, f"p{i}", {T1: 1 if i < 9 else 0, T2: 1}, BOTH)
    results = survey_results(engine)
    assert _by_trial(results)[T1]["appropriate_share"] == pytest.approx(0.9)
    assert results["trials_over_90pct_appropriate"] == 1


@pytest.mark.parametrize("state", [3, -1])
def test_a_state_outside_sliding_appropriate_excessive_is_refused(tmp_path, state):
    engine = open_db(tmp_path / "s.sqlite")
    with pytest.raises(InputError, match="must be 0 \\(sliding\\), 1 \\(appropriate\\) or 2"):
        record_submission(engine, "ann", {T1: state, T2: 1}, BOTH)
    assert survey_results(engine)["submissions"] == 0


def test_an_answer_to_a_trial_outside_the_survey_is_refused_even_with_all_the_others(
        tmp_path):
    engine = open_db(tmp_path / "s.sqlite")
    with pytest.raises(InputError, match="not a trial of this survey") as exc:
        record_submission(engine, "ann", {T1: 1, T2: 1, ("cup", "t9"): 2}, BOTH)
    assert exc.value.value == "cup/t9"
    results = survey_results(engine)
    assert results["submissions"] == 0 and results["trials"] == []


@pytest.fixture
def dataset(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    trials = []
    for obj in ("rice_ball", "sandwich"):
        t = make_trial(object_name=obj, trial_id="trial_01", seed=1)
        frames = [np.full((32, 32, 3), 40 * k, np.uint8) for k in range(3)]
        t.camera_path = write_mp4(tmp_path / f"{obj}.mp4", frames, [0.0, 0.5, 1.0])
        trials.append(t)
    ds.add_trials(trials)
    return ds


def test_the_app_serves_and_takes_answers_for_its_own_trials_only(dataset, tmp_path):
    app = create_app(dataset.root, tmp_path / "s.sqlite", ["rice_ball"])
    client = TestClient(app, client=("127.0.0.1", 50000), raise_server_exceptions=False)
    assert client.get("/video/rice_ball/trial_01").status_code == 200
    r = client.get("/video/sandwich/trial_01")  # in the dataset, with a video, not surveyed
    assert r.status_code == 404 and r.json()["detail"] == "no such trial in this survey"
    r = client.post("/api/submit", json={"participant": "ann", "answers": {
        "rice_ball/trial_01": 1, "sandwich/trial_01": 2}})
    assert r.status_code == 422 and "sandwich/trial_01" in r.json()["detail"]
    assert client.get("/api/results").json()["participants"] == 0


def test_a_name_of_exactly_the_maximum_length_is_accepted(tmp_path):
    engine = open_db(tmp_path / "s.sqlite")
    assert record_submission(engine, "x" * NAME_MAX, {T1: 1}, {T1}).already_recorded is False
    with pytest.raises(InputError, match=f"at most {NAME_MAX}"):
        record_submission(engine, "y" * (NAME_MAX + 1), {T1: 1}, {T1})


def test_the_ratings_name_a_repeated_participant_as_last_entered(tmp_path):
    db = _old_db(tmp_path / "old.sqlite", [
        ("alice", "2025-01-01 10:00:00", {"cup/t1": 0}),
        ("Alice B.", "2025-01-01 10:30:00", {"cup/t2": 2}),  # "alice b." is someone else
        ("ALICE", "2025-01-01 10:05:00", {"cup/t2": 1}),
    ])
    rows = survey_ratings(open_db(db, create=False))
    assert [(r["participant"], r["trial_id"], r["state"]) for r in rows] == [
        ("ALICE", "t1", 0), ("ALICE", "t2", 1), ("Alice B.", "t2", 2)]


def test_a_submission_without_a_time_counts_as_the_oldest(tmp_path):
    # a row an old graspstate stored without created_at: a dated answer of the same person
    # supersedes it
    db = _old_db(tmp_path / "old.sqlite", [
        ("ann", "2025-01-01 10:00:00", {"cup/t1": 1}),
        ("Ann", None, {"cup/t1": 0}),
    ])
    engine = open_db(db, create=False)
    results = survey_results(engine)
    assert _by_trial(results)[T1]["counts"] == {"sliding": 0, "appropriate": 1, "excessive": 0}
    assert results["superseded_answers"] == 1
    (row,) = survey_ratings(engine)
    assert (row["participant"], row["state"]) == ("ann", 1)


def test_a_name_is_stored_without_its_surrounding_spaces(tmp_path):
    engine = open_db(tmp_path / "s.sqlite")
    record_submission(engine, "  Ann Lee  ", {T1: 2}, {T1})
    (row,) = survey_ratings(engine)
    assert row["participant"] == "Ann Lee"
