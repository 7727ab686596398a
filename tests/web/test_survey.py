"""The survey app against a real uvicorn server on 127.0.0.1, driven over HTTP."""

import json
import socket
import sqlite3
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
import uvicorn

from graspstate.cli import main
from graspstate.data.camera import write_mp4
from graspstate.data.store import Dataset
from graspstate.errors import InputError
from graspstate.web.survey_app import create_app
from graspstate.web.survey_store import (
    AlreadySubmitted,
    open_db,
    record_submission,
    survey_results,
)


@pytest.fixture
def dataset(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    trials = []
    for obj in ("rice_ball", "sandwich"):
        for i in (1, 2):
            t = make_trial(object_name=obj, trial_id=f"trial_0{i}", seed=i)
            frames = [np.full((32, 32, 3), 40 * k, np.uint8) for k in range(3)]
            t.camera_path = write_mp4(tmp_path / f"{obj}{i}.mp4", frames, [0.0, 0.5, 1.0])
            trials.append(t)
    trials.append(make_trial(object_name="paper_cup", trial_id="no_video"))
    ds.add_trials(trials)
    return ds


@pytest.fixture
def server(dataset, tmp_path):
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    app = create_app(dataset.root, tmp_path / "survey.sqlite")
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not srv.started and time.monotonic() < deadline:
        time.sleep(0.02)
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    thread.join(5)


def _post(url, body):
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=5) as resp:
        return json.loads(resp.read())


def test_participants_rate_videos_and_the_tally_is_right(server, tmp_path, capsys):
    with urllib.request.urlopen(server + "/", timeout=5) as resp:
        page = resp.read().decode()
    assert page.count("<video") == 4 and "no_video" not in page
    with urllib.request.urlopen(server + "/video/rice_ball/trial_01", timeout=5) as resp:
        assert resp.headers["content-type"] == "video/mp4" and len(resp.read()) > 100
    keys = ["rice_ball/trial_01", "rice_ball/trial_02", "sandwich/trial_01",
            "sandwich/trial_02"]
    for person, ratings in (("p1", [1, 1, 1, 2]), ("p2", [1, 0, 1, 2]), ("p3", [1, 1, 1, 1])):
        _post(server + "/api/submit", {"participant": person,
                                       "answers": dict(zip(keys, ratings, strict=True))})
    with pytest.raises(urllib.error.HTTPError) as exc:
        _post(server + "/api/submit", {"participant": "p4",
                                       "answers": {"rice_ball/trial_01": 1, "nope/x": 1}})
    assert exc.value.code == 422
    with urllib.request.urlopen(server + "/api/results", timeout=5) as resp:
        results = json.loads(resp.read())
    assert results["participants"] == 3  # the rejected submission stored nothing
    by_key = {f"{t['object']}/{t['trial_id']}": t for t in results["trials"]}
    assert by_key["rice_ball/trial_01"]["counts"] == {"sliding": 0, "appropriate": 3,
                                                      "excessive": 0}
    assert by_key["sandwich/trial_02"]["appropriate_share"] == pytest.approx(1 / 3)
    assert results["trials_over_90pct_appropriate"] == 2
    png = tmp_path / "survey.png"
    assert main(["survey", "report", "--db", str(tmp_path / "survey.sqlite"), "--png",
                 str(png), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["trials"] == results["trials"] and png.stat().st_size > 1000


def test_invalid_state_is_rejected(server):
    with pytest.raises(urllib.error.HTTPError) as exc:
        _post(server + "/api/submit", {"participant": "p", "answers": {"rice_ball/trial_01": 7}})
    assert exc.value.code == 422 and "must be 0" in exc.value.read().decode()


KEYS = ["rice_ball/trial_01", "rice_ball/trial_02", "sandwich/trial_01", "sandwich/trial_02"]


def _results(server):
    with urllib.request.urlopen(server + "/api/results", timeout=5) as resp:
        return json.loads(resp.read())


def test_a_repeat_submission_is_refused_with_409_and_not_counted(server):
    answers = dict.fromkeys(KEYS, 1)
    assert _post(server + "/api/submit", {"participant": "alice", "answers": answers})
    for name in ("alice", "  alice "):
        with pytest.raises(urllib.error.HTTPError) as exc:
            _post(server + "/api/submit", {"participant": name,
                                           "answers": dict.fromkeys(KEYS, 2)})
        assert exc.value.code == 409 and "alice" in exc.value.read().decode()
    results = _results(server)
    assert results["participants"] == 1
    assert {t["responses"] for t in results["trials"]} == {1}
    assert all(t["counts"]["excessive"] == 0 for t in results["trials"])


def test_every_survey_trial_needs_an_answer(server):
    with pytest.raises(urllib.error.HTTPError) as exc:
        _post(server + "/api/submit", {"participant": "bob",
                                       "answers": {KEYS[0]: 1, KEYS[2]: 0}})
    body = exc.value.read().decode()
    assert exc.value.code == 422
    assert "rice_ball/trial_02" in body and "sandwich/trial_02" in body
    assert KEYS[0] not in body
    assert _results(server)["participants"] == 0


def test_report_on_a_missing_database_is_an_error_and_creates_nothing(tmp_path, capsys):
    typo = tmp_path / "typo.sqlite"
    assert main(["survey", "report", "--db", str(typo)]) == 2
    err = capsys.readouterr().err
    assert str(typo) in err and "no such survey database" in err
    assert not typo.exists()
    empty = tmp_path / "empty.sqlite"
    sqlite3.connect(empty).close()
    assert main(["survey", "report", "--db", f"sqlite:///{empty}"]) == 2
    assert "not a survey database" in capsys.readouterr().err


def _schema_1_db(path, names):
    """A survey database as graspstate wrote it before participant names were unique."""
    con = sqlite3.connect(path)
    with con:
        con.executescript("""
            CREATE TABLE participant (id INTEGER PRIMARY KEY, name VARCHAR(200),
                                      created_at DATETIME);
            CREATE TABLE rating (id INTEGER PRIMARY KEY, participant_id INTEGER,
                                 object VARCHAR(128), trial_id VARCHAR(128), state INTEGER,
                                 UNIQUE (participant_id, object, trial_id));""")
        for i, name in enumerate(names, 1):
            con.execute("INSERT INTO participant VALUES (?, ?, '2025-01-01 00:00:00')",
                        (i, name))
            con.execute("INSERT INTO rating VALUES (?, ?, 'cup', 't1', 1)", (i, i))
    con.close()
    return path


def test_a_database_from_before_unique_names_is_upgraded_in_place(tmp_path):
    old = _schema_1_db(tmp_path / "old.sqlite", ["alice"])
    engine = open_db(old)
    with pytest.raises(AlreadySubmitted, match="alice"):
        record_submission(engine, "alice", {("cup", "t1"): 2}, {("cup", "t1")})
    assert record_submission(engine, "bob", {("cup", "t1"): 2}, {("cup", "t1")}) == 2
    assert survey_results(open_db(old, create=False))["participants"] == 2
    doubled = _schema_1_db(tmp_path / "doubled.sqlite", ["alice", "bob", "bob"])
    with pytest.raises(InputError, match=r"repeat.*: bob$"):
        open_db(doubled)
    assert survey_results(open_db(doubled, create=False))["participants"] == 3
