"""The openai SDK against a local server that speaks the chat-completions protocol."""

from __future__ import annotations

import base64
import io
import json
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
import pytest
from PIL import Image

from graspstate.data.camera import read_frame_times, read_mp4, write_mp4
from graspstate.data.store import Dataset
from graspstate.supervisor.backends.base import BackendError, UnreachableError
from graspstate.supervisor.backends.openai_chat import OpenAIChatBackend, sample_times
from graspstate.supervisor.cache import cache_key
from graspstate.supervisor.prompt import LabelRequest, Reference
from graspstate.supervisor.runner import label_dataset, source_of, video_ref
from graspstate.supervisor.schema import LABEL_JSON_SCHEMA
from graspstate.video import ensure_composites, format_mmss

from .servers import OpenAIServer, Reply, closed_port_url
from .synthetic import make_trial


@pytest.fixture
def server() -> Iterator[OpenAIServer]:
    with OpenAIServer() as s:
        yield s


def backend(server: OpenAIServer, **kw: object) -> OpenAIChatBackend:
    opts: dict = {"api_key": "sk-test", "base_url": server.url + "/v1", "model": "qwen2.5-vl"}
    opts.update(kw)
    return OpenAIChatBackend(**opts)


def request(ds: Dataset, k: int = 1) -> LabelRequest:
    comps = ensure_composites(ds, "paper_cup")
    refs = []
    for r in ("trial_0", "trial_1")[:k]:
        h = ds.load("paper_cup", r).human_annotation
        refs.append(Reference(video_ref(r, comps[r]), h.t_grasp_s, h.t_deform_s))
    return LabelRequest("paper_cup", video_ref("trial_3", comps["trial_3"]), tuple(refs))


def test_sample_times_grid_keeps_last_and_caps() -> None:
    t = np.arange(0, 5.01, 0.1)
    idx = sample_times(t, 2.0, 100)
    assert np.allclose(t[idx], np.r_[np.arange(0, 5.01, 0.5)])
    assert idx[-1] == t.size - 1
    assert sample_times(t, 2.0, 4).size == 4


def test_frames_are_data_uris_each_after_its_index_and_time(ds: Dataset,
                                                            server: OpenAIServer) -> None:
    req = request(ds)
    result = backend(server, frame_fps=2.0).label(req)
    assert result.label is not None and result.reply.model == "qwen2.5-vl"
    assert (result.reply.input_tokens, result.reply.output_tokens) == (900, 30)
    (call,) = server.calls("/v1/chat/completions")
    assert call.headers["authorization"] == "Bearer sk-test"
    body = call.json()
    assert body["model"] == "qwen2.5-vl" and body["temperature"] == 0.0
    assert body["response_format"] == {"type": "json_schema", "json_schema": {
        "name": "grasp_label", "schema": LABEL_JSON_SCHEMA, "strict": True}}
    (msg,) = body["messages"]
    content = msg["content"]
    images = [i for i, c in enumerate(content) if c["type"] == "image_url"]
    frames, times = read_mp4(req.target.path)
    idx = sample_times(times, 2.0, 48)
    assert len(images) == 2 * idx.size                       # reference, then target
    target_images = images[idx.size:]
    for n, (i, f) in enumerate(zip(target_images, idx, strict=True)):
        label = content[i - 1]
        assert label == {"type": "text", "text": f"frame {f} t={format_mmss(times[f])}"}
        url = content[i]["image_url"]["url"]
        assert url.startswith("data:image/jpeg;base64,")
        if n in (0, idx.size - 1):
            img = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
            assert np.abs(img.astype(float) - frames[f].astype(float)).mean() < 6.0
    texts = " ".join(c["text"] for c in content if c["type"] == "text")
    h = req.references[0]
    assert f"t_grasp = {format_mmss(h.t_grasp_s, 2)}, t_deform = " \
           f"{format_mmss(h.t_deform_s, 2)}" in texts
    assert texts.index("Reference example 1") < texts.index("Target video")


def test_video_url_mode_sends_whole_videos(ds: Dataset, server: OpenAIServer) -> None:
    req = request(ds)
    backend(server, video="video_url").label(req)
    content = server.calls("/v1/chat/completions")[0].json()["messages"][0]["content"]
    vids = [c["video_url"]["url"] for c in content if c["type"] == "video_url"]
    assert [base64.b64decode(v.split(",", 1)[1]) for v in vids] == [
        req.references[0].video.path.read_bytes(), req.target.path.read_bytes()]


def test_429_then_success(ds: Dataset, server: OpenAIServer) -> None:
    server.script(Reply(status=429))
    assert backend(server).label(request(ds)).label is not None
    assert len(server.calls("/v1/chat/completions")) == 2


def test_persistent_503_and_timeout_are_backend_errors(ds: Dataset,
                                                       server: OpenAIServer) -> None:
    server.script(*[Reply(status=503)] * 3)
    with pytest.raises(BackendError, match="503"):
        backend(server, max_retries=2).label(request(ds))
    server.script(Reply(delay_s=3.0))
    with pytest.raises(BackendError, match=r"(?i)timed out|timeout") as err:
        backend(server, max_retries=0, timeout_s=0.5).label(request(ds))
    assert not isinstance(err.value, UnreachableError)  # it did connect


def test_a_refused_connection_is_unreachable_and_names_the_server_and_the_cause(
        ds: Dataset) -> None:
    url = closed_port_url() + "/v1"
    b = OpenAIChatBackend(api_key="sk-test", base_url=url, model="m", max_retries=0)
    with pytest.raises(UnreachableError, match=re.escape(url) + ".*(?i:connection refused)"):
        b.label(request(ds))


def test_evaluate_sg_with_no_server_sends_one_request_and_says_why_it_stopped(
        ds: Dataset) -> None:
    from graspstate.evaluation.sg import evaluate_sg

    b = OpenAIChatBackend(api_key="sk-test", base_url=closed_port_url() + "/v1", model="m",
                          max_retries=0)
    result = evaluate_sg(ds, b, shots=(0, 1, 2), objects=["paper_cup"], use_cache=False)
    assert result["requests"] == 1 and len(result["failures"]) == result["targets"] == 36
    # the one request sent is k=0's, the same for its 4 targets; the others were not sent
    (stopped, n_stopped), (first, n_first) = result["failure_reasons"].items()
    assert n_first == 4 and first.startswith("request failed: cannot reach")
    assert n_stopped == 32 and stopped.startswith("not sent: sending stopped after the "
                                                  "server could not be reached (cannot reach")


def test_length_cut_and_bad_times_are_retried_with_the_reason(ds: Dataset,
                                                              server: OpenAIServer) -> None:
    server.script(Reply(text='{"reasoning": "very lo', finish="length"),
                  Reply(text=json.dumps({"reasoning": "r", "t_grasp": "00:04.0",
                                         "t_deform": "00:02.0"})))
    summary = label_dataset(ds, backend(server), shots=1, objects=["paper_cup"])
    assert summary.labelled == 1 and summary.requests == 3 and not summary.failures
    msgs = server.calls("/v1/chat/completions")[2].json()["messages"]
    assert [m["role"] for m in msgs] == ["user", "assistant", "user", "assistant", "user"]
    assert "cut off" in msgs[2]["content"] and "before t_grasp" in msgs[4]["content"]
    (ann,) = ds.load("paper_cup", "new_4").annotations
    assert ann.source == f"supervisor:openai:qwen2.5-vl@{server.url}/v1"
    assert (ann.t_grasp_s, ann.t_deform_s) == (1.3, 3.3)


def test_two_servers_serving_one_model_name_share_no_cache_or_source(ds: Dataset) -> None:
    with OpenAIServer() as a, OpenAIServer() as b:
        first = label_dataset(ds, backend(a), shots=1, objects=["paper_cup"])
        second = label_dataset(ds, backend(b), shots=1, objects=["paper_cup"])
        assert (first.requests, first.labelled) == (1, 1)
        assert (second.requests, second.cache_hits, second.labelled) == (1, 0, 1)
        assert len(b.calls("/v1/chat/completions")) == 1
    sources = [ann.source for ann in ds.load("paper_cup", "new_4").annotations]
    assert sources == [f"supervisor:openai:qwen2.5-vl@{a.url}/v1",
                       f"supervisor:openai:qwen2.5-vl@{b.url}/v1"]


def test_base_url_is_normalised_in_the_cache_key(ds: Dataset) -> None:
    req = request(ds)

    def key(url: str) -> str:
        return cache_key(OpenAIChatBackend("m", api_key="k", base_url=url), req)

    same = key("http://127.0.0.1:9/v1")
    assert key("HTTP://127.0.0.1:9/v1/") == same
    assert key("http://user:secret@127.0.0.1:9/v1") == same  # credentials are not recorded
    assert key("http://127.0.0.1:10/v1") != same
    assert key("http://127.0.0.1:9/v2") != same
    b = OpenAIChatBackend("m", api_key="k", base_url="http://user:secret@127.0.0.1:9/v1/")
    assert b.endpoint == "http://127.0.0.1:9/v1" and "secret" not in source_of(b)



def test_a_query_string_secret_reaches_neither_the_source_nor_the_cache(ds: Dataset,
                                                                       server: OpenAIServer
                                                                       ) -> None:
    req = request(ds)

    def key(url: str) -> str:
        return cache_key(OpenAIChatBackend("m", api_key="k", base_url=url), req)

    plain = key("http://127.0.0.1:9/v1")
    assert key("http://127.0.0.1:9/v1?api_key=SECRET123") == plain
    assert key("http://127.0.0.1:9/v1/?api_key=OTHER#frag") == plain
    b = backend(server, base_url=server.url + "/v1?api_key=SECRET123")
    assert b.endpoint == f"{server.url}/v1" and "SECRET123" not in source_of(b)
    summary = label_dataset(ds, b, shots=1, objects=["paper_cup"])
    assert (summary.requests, summary.labelled) == (1, 1)
    (call,) = server.calls("/v1/chat/completions")  # the route, then the gateway's query
    assert urlsplit(call.path).path == "/v1/chat/completions"
    assert parse_qs(urlsplit(call.path).query) == {"api_key": ["SECRET123"]}
    (ann,) = ds.load("paper_cup", "new_4").annotations
    assert ann.source == f"supervisor:openai:qwen2.5-vl@{server.url}/v1"
    cached = list((ds.cache_dir("supervisor") / "responses").rglob("*.json"))
    assert cached and not any("SECRET123" in p.read_text() or "api_key" in p.read_text()
                              for p in cached)
    again = label_dataset(ds, backend(server), shots=1, objects=["paper_cup"], relabel=True)
    assert (again.requests, again.cache_hits) == (0, 1)  # one server, one cache entry

def test_a_base_url_query_is_sent_with_every_request(ds: Dataset, server: OpenAIServer,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    # Azure-style gateways need ?api-version=...; from OPENAI_BASE_URL as from base_url
    monkeypatch.setenv("OPENAI_BASE_URL", server.url + "/v1/?api-version=2024-06-01&tag=a b")
    b = OpenAIChatBackend("qwen2.5-vl", api_key="k", max_retries=0)
    assert b.endpoint == f"{server.url}/v1"
    assert b.label(request(ds)).label is not None
    assert b.label(request(ds)).label is not None
    calls = server.calls("/v1/chat/completions")
    assert len(calls) == 2
    for call in calls:
        assert parse_qs(urlsplit(call.path).query) == {"api-version": ["2024-06-01"],
                                                       "tag": ["a b"]}


PEAK_RSS_SCRIPT = """
import json, re, sys
from pathlib import Path
from graspstate.data.camera import read_frame_times
from graspstate.supervisor.backends.openai_chat import OpenAIChatBackend
from graspstate.supervisor.prompt import VideoRef

def kib(key):  # this process's own figures (ru_maxrss would carry the parent's over exec)
    text = Path("/proc/self/status").read_text()
    return int(re.search(key + r":\\s+(\\d+) kB", text).group(1))

path = Path(sys.argv[1])
read_frame_times(path)
b = OpenAIChatBackend("m", api_key="k", base_url="http://127.0.0.1:9/v1", max_frames=4)
b.video_content(VideoRef("warm", Path(sys.argv[2]), "warm", 10.0, 1.0))
Path("/proc/self/clear_refs").write_text("5")  # peak RSS := current RSS
before = kib("VmRSS")
parts = b.video_content(VideoRef("t", path, "sha", 10.0, 10.0))
print(json.dumps({"grew_bytes": (kib("VmHWM") - before) * 1024,
                  "texts": [p["text"] for p in parts if p["type"] == "text"]}))
"""


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc")
def test_only_the_sampled_frames_are_decoded_into_memory(tmp_path: Path) -> None:
    h, w, n = 480, 640, 120
    yy, xx = np.mgrid[0:h, 0:w]
    times = np.arange(n) / 10.0
    frames = (np.stack([(xx + 3 * i) % 256, (yy + 2 * i) % 256, np.full_like(xx, i)],
                       axis=-1).astype(np.uint8) for i in range(n))
    big = write_mp4(tmp_path / "big.mp4", frames, times, fps=10.0)
    warm = write_mp4(tmp_path / "warm.mp4", [np.zeros((h, w, 3), np.uint8)] * 2, [0.0, 0.1])
    run = subprocess.run([sys.executable, "-c", PEAK_RSS_SCRIPT, str(big), str(warm)],
                         capture_output=True, text=True, timeout=120, check=True)
    out = json.loads(run.stdout)
    idx = sample_times(read_frame_times(big), 2.0, 4)
    assert out["texts"] == [f"frame {i} t={format_mmss(times[i])}" for i in idx]
    decoded_all = n * h * w * 3
    assert out["grew_bytes"] < decoded_all / 4, out  # all of them: ~ decoded_all


def test_the_frame_memo_keeps_only_the_most_recent_videos(ds: Dataset,
                                                          server: OpenAIServer) -> None:
    comps = ensure_composites(ds, "paper_cup")
    refs = [video_ref(t, comps[t]) for t in ("trial_0", "trial_1", "trial_2")]
    b = backend(server, max_frames=2, frame_cache_videos=2)
    for v in (refs[0], refs[1], refs[0], refs[2]):
        b.video_content(v)
    assert list(b._frames) == [refs[0].sha256, refs[2].sha256]


def test_the_prompt_states_the_trials_own_force_steps(tmp_path: Path,
                                                      server: OpenAIServer) -> None:
    trial = make_trial(tmp_path, "tofu", "new_0", contact_step=3, deform_step=8, seed=5,
                       annotate=False)
    trial.force_steps_N = tuple(round(0.05 * (i + 1), 2) for i in range(14))
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([trial.validate()])
    summary = label_dataset(ds, backend(server, max_frames=2), shots=0)
    assert summary.labelled == 1
    content = server.calls("/v1/chat/completions")[0].json()["messages"][0]["content"]
    intro = content[0]["text"]
    assert "14 steps from 0.05 N to 0.7 N, 0.05 N apart" in intro
    assert "0.1 N per step" not in intro


def test_a_refusal_is_the_failure_reason_and_is_replayed_from_the_cache(
        ds: Dataset, server: OpenAIServer) -> None:
    refusal = "I'm sorry, I cannot help with that request."
    server.script(*[Reply(refusal=refusal)] * 2)
    assert refusal in (backend(server).label(request(ds)).error or "")
    server.script(*[Reply(refusal=refusal)] * 2)
    summary = label_dataset(ds, backend(server), shots=1, objects=["paper_cup"],
                            max_attempts=2)
    (failure,) = summary.failures
    assert "refused" in failure["reason"] and refusal in failure["reason"], failure
    msgs = server.calls("/v1/chat/completions")[-1].json()["messages"]
    assert refusal in msgs[2]["content"]                       # the retry says why
    again = label_dataset(ds, backend(server), shots=1, objects=["paper_cup"],
                          max_attempts=2)
    assert (again.requests, again.cache_hits) == (0, 2)
    assert again.failures == summary.failures


def test_the_openai_api_without_a_key_is_refused_before_any_request(
        monkeypatch: pytest.MonkeyPatch, server: OpenAIServer) -> None:
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    with pytest.raises(BackendError, match="OPENAI_API_KEY"):
        OpenAIChatBackend()
    OpenAIChatBackend(base_url=server.url + "/v1")             # a local server needs none


@pytest.mark.parametrize(("model", "option", "sent"), [
    ("qwen2.5-vl", None, 0.0),
    ("gpt-4o", None, 0.0),
    ("o3-mini", None, None),   # reasoning models refuse any temperature but their default
    ("gpt-5", None, None),
    ("o4-mini", 0.0, 0.0),     # an explicit value is sent as given
])
def test_temperature_is_left_out_for_reasoning_models_unless_given(
        ds: Dataset, server: OpenAIServer, model: str, option: float | None,
        sent: float | None) -> None:
    b = backend(server, model=model, temperature=option)
    b.label(request(ds, k=0))
    (call,) = server.calls("/v1/chat/completions")
    body = call.json()
    assert body["model"] == model and body.get("temperature") == sent
    assert ("temperature" in body) == (sent is not None)
    assert b.cache_identity()["temperature"] == sent


def test_a_connection_dropped_after_the_request_is_no_unreachable_server(ds: Dataset) -> None:
    # the SDK's APIConnectionError covers it too: it was an UnreachableError, which stops the
    # labeller's sending at once, though the server had taken the request
    import socket
    import threading

    accepted = []
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def serve() -> None:
        conn, _ = srv.accept()
        accepted.append(1)
        conn.recv(65536)
        conn.close()  # no reply

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{srv.getsockname()[1]}/v1"
    b = OpenAIChatBackend(api_key="sk-test", base_url=url, model="m", max_retries=0)
    with pytest.raises(BackendError, match=r"the connection to the OpenAI-compatible server "
                                           r"at .* failed") as err:
        b.label(request(ds))
    thread.join(timeout=5)
    srv.close()
    assert accepted == [1] and not isinstance(err.value, UnreachableError)
