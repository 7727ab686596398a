"""The survey app against a real uvicorn server on 127.0.0.1, driven over HTTP."""

import json
import socket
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
from graspstate.web.survey_app import create_app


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
