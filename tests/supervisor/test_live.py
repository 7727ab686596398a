"""Against the real services; run only when the key is set (``pytest -m live``)."""

from __future__ import annotations

import os

import pytest

from graspstate.data.store import Dataset
from graspstate.supervisor.prompt import LabelRequest, Reference
from graspstate.supervisor.runner import video_ref
from graspstate.video import ensure_composites

pytestmark = pytest.mark.live


def _request(ds: Dataset) -> LabelRequest:
    comps = ensure_composites(ds, "rice_ball")
    h = ds.load("rice_ball", "trial_0").human_annotation
    return LabelRequest("rice_ball", video_ref("trial_2", comps["trial_2"]),
                        (Reference(video_ref("trial_0", comps["trial_0"]), h.t_grasp_s,
                                   h.t_deform_s),))


@pytest.mark.skipif(not os.environ.get("GEMINI_API_KEY"), reason="GEMINI_API_KEY not set")
def test_gemini_live(ds: Dataset) -> None:
    from graspstate.supervisor.backends.gemini import GeminiBackend
    result = GeminiBackend(model=os.environ.get("GRASPSTATE_GEMINI_MODEL",
                                                "gemini-3.1-pro-preview")).label(_request(ds))
    assert result.label is not None, result.error
    assert result.reply.input_tokens > 0


@pytest.mark.skipif(not os.environ.get("OPENAI_API_KEY"), reason="OPENAI_API_KEY not set")
def test_openai_live(ds: Dataset) -> None:
    from graspstate.supervisor.backends.openai_chat import OpenAIChatBackend
    result = OpenAIChatBackend(model=os.environ.get("GRASPSTATE_OPENAI_MODEL", "gpt-4o"),
                               base_url=os.environ.get("OPENAI_BASE_URL"),
                               max_frames=16).label(_request(ds))
    assert result.label is not None, result.error
