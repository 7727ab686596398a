"""The openai SDK against a local server that speaks the chat-completions protocol."""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Iterator

import numpy as np
import pytest
from PIL import Image

from graspstate.data.camera import read_mp4
from graspstate.data.store import Dataset
from graspstate.supervisor.backends.base import BackendError
from graspstate.supervisor.backends.openai_chat import OpenAIChatBackend, sample_times
from graspstate.supervisor.prompt import LabelRequest, Reference
from graspstate.supervisor.runner import label_dataset, video_ref
from graspstate.supervisor.schema import LABEL_JSON_SCHEMA
from graspstate.video import ensure_composites, format_mmss

from .servers import OpenAIServer, Reply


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
    with pytest.raises(BackendError, match=r"(?i)timed out|timeout"):
        backend(server, max_retries=0, timeout_s=0.5).label(request(ds))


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
    assert ann.source == "supervisor:openai:qwen2.5-vl"
    assert (ann.t_grasp_s, ann.t_deform_s) == (1.3, 3.3)
