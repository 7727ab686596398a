"""``graspstate demo --backend openai`` against the local OpenAI-protocol server.

The demo's supervisor stages (the SG evaluation and the field labels) run for real and talk
to the server; the simulator, the GSP and the closed loop are replaced by fast stand-ins
(hand-made trials with video, canned results), which have tests of their own.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from graspstate.cli import main

from .servers import OpenAIServer, closed_port_url
from .synthetic import make_trial


@pytest.fixture
def fast_demo_stages(monkeypatch: pytest.MonkeyPatch, stub_demo_training: None) -> None:
    import graspstate.sim as sim
    from graspstate.data.store import Dataset

    def simulate_dataset(out: Path, objects, n_trials: int, seed: int) -> Dataset:
        videos = out.parent / "videos"
        videos.mkdir(parents=True, exist_ok=True)
        trials = []
        for j, obj in enumerate(objects):
            for i in range(n_trials):
                t = make_trial(videos, obj, f"trial_{i + 1:02d}", contact_step=2 + i % 2,
                               deform_step=8 + i % 3, seed=10 * j + i)
                a = t.annotations[0]
                t.extra = {"ground_truth": {"t_grasp_s": a.t_grasp_s,
                                            "t_deform_s": a.t_deform_s, "seed": 1000 + i}}
                trials.append(t)
        ds = Dataset.create(out)
        ds.add_trials(trials)
        return ds

    monkeypatch.setattr(sim, "simulate_dataset", simulate_dataset)


def test_the_demo_labels_with_a_local_openai_server(tmp_path: Path, capsys,
                                                    fast_demo_stages: None) -> None:
    out = tmp_path / "demo_out"
    with OpenAIServer() as server:
        code = main(["demo", "--out", str(out), "--json", "--backend", "openai",
                     "--base-url", server.url + "/v1", "--api-key", "k", "--model", "local-vlm",
                     "--max-frames", "8"])
        captured = capsys.readouterr()
        assert code == 0, captured.err
        calls = server.calls("/chat/completions")
    report = json.loads(captured.out)
    assert (report["backend"], report["model"]) == ("openai", "local-vlm")
    # 3 objects x 4 trials: 2 anchors each, the supervisor labels the other 2 (one request
    # each, the server's answers being valid), and the SG evaluation's requests before them
    summary = report["field_labels"]["summary"]
    assert summary["labelled"] == 6 and not summary["failures"]
    assert summary["requests"] == 6 and len(calls) > 6
    for call in calls:
        body = call.json()
        assert call.headers["authorization"] == "Bearer k"
        assert body["model"] == "local-vlm"
        images = [part for m in body["messages"] if isinstance(m["content"], list)
                  for part in m["content"] if part.get("type") == "image_url"]
        assert 0 < len(images) <= 3 * 8  # at most 8 frames of each video (2 references)
    assert (out / "demo.json").is_file() and not (out / ".demo-staging").exists()


def test_the_demo_stops_when_the_supervisor_server_cannot_be_reached(
        tmp_path: Path, capsys, fast_demo_stages: None) -> None:
    # nothing listening: every SG-evaluation label failed and the demo printed tables of
    # 0.00 and trained on the anchors alone, with exit code 0
    out = tmp_path / "demo_out"
    code = main(["demo", "--out", str(out), "--backend", "openai",
                 "--base-url", closed_port_url() + "/v1", "--api-key", "k", "--model", "m"])
    captured = capsys.readouterr()
    assert code == 1 and captured.out == ""
    (line,) = [x for x in captured.err.splitlines() if x.startswith("error:")]
    assert "every label of the supervisor evaluation failed (108 of 108)" in line
    assert "cause: request failed: cannot reach the OpenAI-compatible server" in line
    assert not out.exists()  # nothing left behind
