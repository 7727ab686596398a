"""``graspstate video``, ``label`` and ``evaluate sg`` end to end, and the kill test."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from graspstate.cli import main
from graspstate.data.store import Dataset

from .servers import GeminiServer, OpenAIServer, Reply


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict]:
    code = main(list(argv))
    out = capsys.readouterr().out
    return code, json.loads(out) if out.strip().startswith("{") else {}


def supervisor_labels(ds: Dataset) -> dict[str, list]:
    return {f"{t.object}/{t.trial_id}": [a for a in t.annotations if not a.is_human]
            for t in ds.trials() if t.human_annotation is None}


def test_video_command_lists_composites(ds: Dataset, capsys) -> None:
    code, out = run_cli(capsys, "video", str(ds.root), "--objects", "paper_cup", "--json")
    assert code == 0 and len(out["videos"]) == 5
    assert all(Path(v["video"]).is_file() for v in out["videos"])


@pytest.mark.parametrize("kind", ["gemini", "openai"])
def test_label_against_local_server_then_rerun_sends_nothing(ds: Dataset, capsys,
                                                             kind: str) -> None:
    server_cls = GeminiServer if kind == "gemini" else OpenAIServer
    with server_cls() as server:
        url = server.url if kind == "gemini" else server.url + "/v1"
        args = ["label", str(ds.root), "--backend", kind, "--base-url", url, "--api-key", "k",
                "--shots", "2", "--concurrency", "2", "--json"]
        if kind == "openai":
            args += ["--model", "local-vlm", "--max-frames", "8"]
        code, first = run_cli(capsys, *args)
        assert code == 0 and first["labelled"] == 3 and first["requests"] == 3
        path = ":generateContent" if kind == "gemini" else "/chat/completions"
        assert len(server.calls(path)) == 3
        assert all(len(v) == 1 for v in supervisor_labels(ds).values())
        code, second = run_cli(capsys, *args)
        assert code == 0 and second["requests"] == 0 and second["labelled"] == 0
        assert second["skipped"] == 11
        assert len(server.calls(path)) == 3


def test_evaluate_sg_json_has_the_paper_layout(ds: Dataset, capsys) -> None:
    code, out = run_cli(capsys, "evaluate", "sg", str(ds.root), "--backend", "heuristic",
                        "--shots", "0,1,2", "--json")
    assert code == 0
    for obj in ("rice_ball", "paper_cup"):
        for k in ("0", "1", "2"):
            cell = out["per_object"][obj][k]
            assert 0.0 <= cell["accuracy"] <= 1.0 and 0.0 <= cell["f1"] <= 1.0
        per_k = out["per_object"][obj]
        assert per_k["2"]["accuracy"] >= 0.95
        assert per_k["2"]["accuracy"] >= per_k["0"]["accuracy"]
    code, again = run_cli(capsys, "evaluate", "sg", str(ds.root), "--shots", "0,1,2", "--json")
    assert again["requests"] == 0 and again["per_object"] == out["per_object"]


def test_bad_input_exits_2_with_one_line(ds: Dataset, capsys) -> None:
    assert main(["label", str(ds.root), "--shots", "7"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "shots=7" in err and "\n" not in err
    assert main(["evaluate", "sg", str(ds.root), "--shots", "0,x"]) == 2


def test_killed_label_run_resumes_without_duplicates_or_losses(ds: Dataset) -> None:
    with GeminiServer(default_delay_s=0.8) as server:
        cmd = [sys.executable, "-m", "graspstate.cli", "label", str(ds.root), "--backend",
               "gemini", "--base-url", server.url, "--api-key", "k", "--shots", "1", "--json"]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                if sum(1 for v in supervisor_labels(ds).values() if v) >= 1:
                    break
                assert proc.poll() is None, proc.stderr.read().decode()
                time.sleep(0.05)
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.wait(timeout=30)
        partial = supervisor_labels(ds)
        done = sum(1 for v in partial.values() if v)
        assert 1 <= done < 3, "the kill must land mid-run"
        sent_before = len(server.calls(":generateContent"))
        result = subprocess.run(cmd, capture_output=True, env=env, timeout=120, check=True)
        summary = json.loads(result.stdout)
        assert summary["labelled"] == 3 - done and not summary["failures"]
        assert summary["skipped"] == 8 + done
        assert len(server.calls(":generateContent")) - sent_before == summary["requests"]
        final = supervisor_labels(ds)
        assert all(len(v) == 1 for v in final.values())        # none lost, none doubled
        for key, anns in partial.items():                       # earlier labels untouched
            if anns:
                assert final[key] == anns
        humans = [t for t in ds.trials() if t.human_annotation is not None]
        assert all(len(t.annotations) == 1 for t in humans)


def test_label_refuses_fewer_references_than_shots(ds: Dataset, capsys) -> None:
    assert main(["label", str(ds.root), "--shots", "2", "--references", "trial_0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "shots=2" in err and "trial_0" in err
    assert all(not v for v in supervisor_labels(ds).values())


def test_label_explains_skips_and_relabel_adds_a_label(ds: Dataset, capsys) -> None:
    base = ["label", str(ds.root), "--json"]
    assert run_cli(capsys, *base, "--shots", "2")[0] == 0
    code, again = run_cli(capsys, *base, "--shots", "1")
    assert code == 0 and again["labelled"] == 0 and again["skipped"] == 11
    (reason,) = [r for r in again["skip_reasons"] if r != "human annotation"]
    assert "shots 2" in reason and "--relabel" in reason
    code, relabel = run_cli(capsys, *base, "--shots", "1", "--relabel")
    assert code == 0 and relabel["labelled"] == 3
    assert all(len(v) == 2 for v in supervisor_labels(ds).values())
    code = main(["label", str(ds.root), "--shots", "1"])          # the table says why
    out = capsys.readouterr().out
    assert code == 0 and "skipped 3: labelled by supervisor:heuristic" in " ".join(out.split())


@pytest.mark.parametrize("command", [["label"], ["evaluate", "sg"]])
def test_attempts_below_one_is_an_input_error(ds: Dataset, capsys, command: list[str]) -> None:
    assert main([*command, str(ds.root), "--attempts", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "attempts=0" in err and "\n" not in err


def test_temperature_option_reaches_the_request_and_is_checked(ds: Dataset, capsys) -> None:
    with GeminiServer() as server:
        args = ["label", str(ds.root), "--backend", "gemini", "--base-url", server.url,
                "--api-key", "k", "--objects", "rice_ball", "--json"]
        code, _ = run_cli(capsys, *args, "--temperature", "0.3")
        assert code == 0
        sent = {c.proto_json()["generationConfig"].get("temperature")
                for c in server.calls(":generateContent")}
        assert sent == {0.3}
        assert main([*args, "--temperature", "3", "--no-cache"]) == 2
        assert "temperature must be in [0, 2], not 3.0" in capsys.readouterr().err
    assert main(["label", str(ds.root), "--temperature", "0.3"]) == 2  # the heuristic has none
    assert "--temperature=0.3: only for --backend gemini or openai" in capsys.readouterr().err


def _openai_eval_args(ds: Dataset, url: str, *extra: str) -> list[str]:
    return ["evaluate", "sg", str(ds.root), "--backend", "openai", "--base-url", url + "/v1",
            "--model", "local-vlm", "--max-frames", "4", "--shots", "1", "--objects",
            "rice_ball", "--attempts", "1", *extra]


def test_evaluate_sg_says_why_every_label_failed_and_exits_1(ds: Dataset, capsys) -> None:
    reason = ("request failed: OpenAI-compatible server error 400: Error code: 400 - model "
              "not loaded")
    with OpenAIServer() as server:
        server.state.default = lambda req: Reply(status=400, error_message="model not loaded")
        code = main(_openai_eval_args(ds, server.url))
        captured = capsys.readouterr()
        text = " ".join(captured.out.split())
        assert code == 1
        assert "failed labels 12 of 12" in text
        assert ("every label failed (12 of 12): the accuracy and F1 are not a measurement of "
                "the supervisor; fix the cause and run again; reasons:") in text
        assert f"12 × {reason}" in text
        code = main(_openai_eval_args(ds, server.url, "--json"))
        captured = capsys.readouterr()
    assert code == 1
    result = json.loads(captured.out)                  # stdout: one JSON object, nothing else
    assert result["targets"] == 12 and len(result["failures"]) == 12
    assert result["failure_reasons"] == {reason: 12}
    assert captured.err.strip() == (
        "every label failed (12 of 12): the accuracy and F1 are not a measurement of the "
        "supervisor; fix the cause and run again (reasons in \"failure_reasons\")")


def test_evaluate_sg_with_some_failed_labels_exits_1_and_counts_them(ds: Dataset,
                                                                     capsys) -> None:
    with OpenAIServer() as server:
        server.script(Reply(status=400, error_message="busy"),
                      Reply(status=400, error_message="busy"))
        code = main(_openai_eval_args(ds, server.url, "--no-cache"))
    text = " ".join(capsys.readouterr().out.split())
    assert code == 1
    assert "failed labels 2 of 12" in text and "2 of 12 labels failed and count as wrong" in text
    assert "2 × request failed: OpenAI-compatible server error 400: Error code: 400 - busy" \
        in text


def test_evaluate_sg_refuses_a_k_given_twice(ds: Dataset, capsys) -> None:
    assert main(["evaluate", "sg", str(ds.root), "--shots", "1,1", "--objects",
                 "rice_ball"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip()
    assert err == "error: --shots='1,1': k=1 is given twice (each k is one row of the table)"


def test_label_reference_that_is_no_trial_says_so(ds: Dataset, capsys) -> None:
    assert main(["label", str(ds.root), "--shots", "1", "--references", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "references='nope'" in err
    assert "object 'paper_cup' has no such trial" in err
    assert "trial_0, trial_1, trial_2, trial_3" in err and "graspstate dataset info" in err
    assert "no human annotation" not in err
    assert all(not v for v in supervisor_labels(ds).values())


BAD_CONNECTION_OPTIONS = [
    (["--base-url", "ftp://x"], "--base-url='ftp://x': must be an http:// or https:// URL"),
    (["--base-url", "notaurl"], "--base-url='notaurl': must be an http:// or https:// URL"),
    (["--base-url", "http:///v1"], "--base-url='http:///v1': names no host"),
    (["--base-url", "http://h:99999/v1"], "has an invalid port"),
    (["--timeout", "0"], "--timeout=0.0: must be a number of seconds > 0"),
    (["--timeout", "-1"], "--timeout=-1.0: must be a number of seconds > 0"),
    (["--timeout", "inf"], "--timeout=inf: must be a number of seconds > 0"),
]


@pytest.mark.parametrize("command", [["label"], ["evaluate", "sg"]], ids=["label", "eval_sg"])
@pytest.mark.parametrize("backend", ["openai", "gemini"])
@pytest.mark.parametrize(("options", "message"), BAD_CONNECTION_OPTIONS,
                         ids=["ftp", "notaurl", "nohost", "badport", "timeout0", "timeout-1",
                              "timeout_inf"])
def test_bad_base_url_or_timeout_is_refused_before_any_request(
        ds: Dataset, capsys, command: list[str], backend: str, options: list[str],
        message: str) -> None:
    with OpenAIServer() as server:
        url = ["--base-url", server.url + "/v1"] if "--base-url" not in options else []
        code = main([*command, str(ds.root), "--shots", "1", "--backend", backend,
                     "--api-key", "k", "--objects", "rice_ball", "--attempts", "1", *url,
                     *options])
        assert not server.state.requests
    captured = capsys.readouterr()
    assert code == 2 and captured.out == ""
    err = captured.err.strip()
    assert err.startswith("error: ") and "\n" not in err and message in err
    assert all(not v for v in supervisor_labels(ds).values())


def test_openai_backend_checks_its_url_and_timeout_too(ds: Dataset, capsys,
                                                       monkeypatch) -> None:
    from graspstate.supervisor.backends.openai_chat import OpenAIChatBackend

    with pytest.raises(ValueError, match="base_url 'ftp://x' must be an http"):
        OpenAIChatBackend(base_url="ftp://x")
    with pytest.raises(ValueError, match="timeout must be a number of seconds > 0, not 0"):
        OpenAIChatBackend(base_url="http://127.0.0.1:9/v1", timeout_s=0)
    monkeypatch.setenv("OPENAI_BASE_URL", "localhost:8000/v1")   # no scheme
    assert main(["label", str(ds.root), "--backend", "openai", "--objects", "rice_ball"]) == 2
    err = capsys.readouterr().err
    assert "OPENAI_BASE_URL 'localhost:8000/v1' must be an http:// or https:// URL" in err
