from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from graspstate.supervisor import prompt as prompt_module
from graspstate.supervisor.backends.base import BackendReply, check_reply
from graspstate.supervisor.backends.heuristic import HeuristicBackend
from graspstate.supervisor.backends.openai_chat import OpenAIChatBackend
from graspstate.supervisor.cache import ResponseCache, cache_key
from graspstate.supervisor.prompt import (
    NO_CAMERA_NOTE,
    PROMPT_VERSION,
    LabelRequest,
    Reference,
    TextPart,
    VideoPart,
    VideoRef,
    prompt_version,
)
from graspstate.supervisor.schema import LABEL_JSON_SCHEMA, LabelError, parse_label, parse_mmss


def answer(**kw: object) -> str:
    base = {"reasoning": "r", "t_grasp": "00:01.3", "t_deform": "00:03.3"}
    base.update(kw)
    return json.dumps(base)


def test_parse_valid_answer_to_seconds() -> None:
    lab = parse_label(answer(t_grasp="00:01.25", t_deform="01:02.5"), 70.0)
    assert (lab.t_grasp_s, lab.t_deform_s, lab.reasoning) == (1.25, 62.5, "r")


def test_parse_accepts_a_json_code_fence() -> None:
    assert parse_label("```json\n" + answer() + "\n```", 5.0).t_deform_s == 3.3


@pytest.mark.parametrize(("text", "reason"), [
    ("", "empty"),
    ('{"reasoning": "r", "t_grasp": "00:01.3"', "not valid JSON"),
    (answer(extra=1), "extra"),
    (json.dumps({"reasoning": "r", "t_grasp": "00:01.3"}), "t_deform"),
    (answer(t_grasp="1.3"), "MM:SS"),
    (answer(t_grasp="00:75.0"), "MM:SS"),
    (answer(t_grasp=1.3), "t_grasp"),
    (answer(t_deform="00:09.0"), "after the end"),
    (answer(t_grasp="00:03.3", t_deform="00:01.3"), "before t_grasp"),
    ('{"reasoning": "r", "t_grasp": "00:01.3", "t_deform": "00:03.3", "t_grasp": "00:02.0"}',
     r"gives 't_grasp' twice \('00:01.3' and '00:02.0'\)"),
])
def test_parse_rejects_with_a_reason(text: str, reason: str) -> None:
    with pytest.raises(LabelError, match=reason):
        parse_label(text, 5.0)


def test_time_just_past_the_end_is_clamped() -> None:
    lab = parse_label(answer(t_deform="00:05.0"), 4.96)
    assert lab.t_deform_s == 4.96
    # the order is checked as answered: the clamp must not make 5.04 > 5.00 look equal
    with pytest.raises(LabelError, match="before t_grasp"):
        parse_label(answer(t_grasp="00:05.04", t_deform="00:05.00"), 5.0)


def test_parse_mmss() -> None:
    assert parse_mmss("02:03.456") == pytest.approx(123.456)
    with pytest.raises(ValueError):
        parse_mmss("2:3")


def test_truncated_output_is_rejected_even_if_it_parses() -> None:
    res = check_reply(BackendReply(answer(), "m", finish_reason="MAX_TOKENS"), 5.0)
    assert res.label is None and "cut off" in (res.error or "")
    assert check_reply(BackendReply(answer(), "m", finish_reason="STOP"), 5.0).label


def test_the_parser_enforces_what_the_schema_sent_to_servers_promises() -> None:
    valid = json.loads(answer())
    assert sorted(valid) == sorted(LABEL_JSON_SCHEMA["properties"])
    assert parse_label(json.dumps(valid), 5.0).t_grasp_s == 1.3
    for key in LABEL_JSON_SCHEMA["required"]:
        with pytest.raises(LabelError, match=key):
            parse_label(json.dumps({k: v for k, v in valid.items() if k != key}), 5.0)
    if LABEL_JSON_SCHEMA["additionalProperties"] is False:
        with pytest.raises(LabelError, match=r"(?i)extra inputs"):
            parse_label(answer(confidence="high"), 5.0)


def _video(name: str, sha: str, force_steps: tuple[float, ...] = ()) -> VideoRef:
    return VideoRef(name, Path(f"/x/{name}.mp4"), sha, 15.0, 6.0, force_steps_N=force_steps)


def _request(ref_times: tuple[float, float] = (1.25, 3.5), fps: float = 15.0, *,
             obj: str = "sandwich", target_sha: str = "sha-t",
             force_steps: tuple[float, ...] = (0.1, 0.2, 0.3),
             target_camera: bool = True) -> LabelRequest:
    target = VideoRef("t", Path("/x/t.mp4"), target_sha, fps, 6.0, force_steps_N=force_steps,
                      has_camera=target_camera)
    refs = (Reference(_video("r1", "sha-1"), *ref_times), Reference(_video("r2", "sha-2"), 1.0,
                                                                     4.0))
    return LabelRequest(obj, target, refs)


def test_prompt_orders_references_before_the_target_each_with_its_times() -> None:
    parts = _request().parts()
    videos = [p for p in parts if isinstance(p, VideoPart)]
    assert [(v.video.trial_id, v.role) for v in videos] == [
        ("r1", "reference"), ("r2", "reference"), ("t", "target")]
    texts = [p.text for p in parts if isinstance(p, TextPart)]
    assert "t_grasp (grasp completion)" in texts[0] and "sandwich" in texts[0]
    i_r1 = parts.index(videos[0])
    assert "t_grasp = 00:01.25, t_deform = 00:03.50" in parts[i_r1 + 1].text
    assert "t_grasp = 00:01.00, t_deform = 00:04.00" in parts[parts.index(videos[1]) + 1].text
    assert isinstance(parts[-1], TextPart) and parts[-2] is videos[2]


def test_a_video_without_camera_is_named_and_versioned_apart() -> None:
    camera = _request()
    texts = [p.text for p in camera.parts() if isinstance(p, TextPart)]
    assert camera.prompt_version == PROMPT_VERSION
    assert NO_CAMERA_NOTE not in texts and not any("no camera" in t for t in texts)
    assert texts[1].endswith("annotated by a person (duration 00:06.0).")
    assert texts[-2] == "Target video to annotate (duration 00:06.0):"
    bare = _request(target_camera=False)
    texts = [p.text for p in bare.parts() if isinstance(p, TextPart)]
    assert bare.prompt_version == PROMPT_VERSION + "+no-camera"
    assert texts[1] == NO_CAMERA_NOTE                         # right after the instructions
    assert texts[2].endswith("annotated by a person (duration 00:06.0).")  # refs have one
    assert texts[-2] == "Target video to annotate (duration 00:06.0, no camera):"
    assert prompt_version([True, False]) == bare.prompt_version == prompt_version([False])


def test_zero_shot_prompt_has_only_the_target() -> None:
    req = LabelRequest("cup", _video("t", "s"))
    assert [p.role for p in req.parts() if isinstance(p, VideoPart)] == ["target"]


def test_cache_key_covers_every_input() -> None:
    b = HeuristicBackend()
    base = cache_key(b, _request())
    assert cache_key(b, _request()) == base
    assert cache_key(b, _request(ref_times=(1.3, 3.5))) != base
    assert cache_key(b, _request(fps=10.0)) != base
    assert cache_key(b, _request().with_feedback("x", "bad")) != base
    other = LabelRequest("sandwich", _request().target, _request().references[::-1])
    assert cache_key(b, other) != base


def _openai(model: str = "m", url: str = "http://127.0.0.1:9/v1", **kw: object
            ) -> OpenAIChatBackend:
    return OpenAIChatBackend(model, api_key="k", base_url=url, **kw)  # type: ignore[arg-type]


def test_cache_key_changes_when_any_one_input_changes(monkeypatch: pytest.MonkeyPatch) -> None:
    base = cache_key(_openai(), _request())
    assert cache_key(_openai(), _request()) == base
    variants = {
        "object": cache_key(_openai(), _request(obj="rice_ball")),
        "model": cache_key(_openai("m2"), _request()),
        "backend options": cache_key(_openai(frame_fps=1.0), _request()),
        "video mode": cache_key(_openai(video="video_url"), _request()),
        "target hash": cache_key(_openai(), _request(target_sha="sha-other")),
        "target force steps": cache_key(_openai(), _request(force_steps=(0.05, 0.1, 0.15))),
        "base_url": cache_key(_openai(url="http://10.0.0.2:8000/v1"), _request()),
        "backend": cache_key(HeuristicBackend(), _request()),
        "target without camera": cache_key(_openai(), _request(target_camera=False)),
    }
    monkeypatch.setattr(prompt_module, "PROMPT_VERSION", PROMPT_VERSION + "-next")
    variants["prompt version"] = cache_key(_openai(), _request())
    assert [name for name, key in variants.items() if key == base] == []
    assert len(set(variants.values())) == len(variants)


def test_prompt_states_the_targets_force_steps_with_three_significant_digits() -> None:
    def intro(steps: tuple[float, ...]) -> str:
        part = _request(force_steps=steps).parts()[0]
        assert isinstance(part, TextPart)
        return part.text

    assert "3 steps from 0.05 N to 0.15 N, 0.05 N apart" in intro((0.05, 0.10, 0.15))
    assert "14 steps from 0.1 N to 1.4 N, 0.1 N apart" in intro(
        tuple(round(0.1 * (i + 1), 1) for i in range(14)))
    assert "4 steps: 0.125, 0.25, 0.5, 1 N" in intro((0.125, 0.25, 0.5, 1.0))
    assert "one step of 0.333 N" in intro((1 / 3,))
    assert "0.1 N per step" not in intro((0.05, 0.10, 0.15))
    unknown = intro(())
    assert "force rises step by step" in unknown and re.search(r"\d N\b", unknown) is None


def test_response_cache_round_trip(tmp_path: Path) -> None:
    cache = ResponseCache(tmp_path)
    reply = BackendReply("text", "m", 10, 2, "STOP")
    assert cache.get("ab" * 32) is None
    cache.put("ab" * 32, reply, {"k": 1})
    assert cache.get("ab" * 32) == reply
