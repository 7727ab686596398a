"""FastAPI survey app: one page with every trial video and three choices per video.

Routes: ``GET /`` the questionnaire (trial order shuffled per page load, so order does not
bias the answers), ``GET /video/{object}/{trial_id}`` the trial's camera video,
``POST /api/submit`` a JSON body ``{"participant": str, "answers": {"obj/tid": 0|1|2}}``
answering every trial with a JSON integer (``true``, ``1.0`` or ``"1"`` is a 422; 422 naming
the missing ones; 409 when that participant already submitted; 503 when the database cannot
be written, nothing stored), ``GET /api/results`` the tallies, to the server's own machine
only (403 from other machines: live tallies would show participants how others rated). No
API console (``/docs``, ``/openapi.json``) is served.
"""

from __future__ import annotations

import html
import ipaddress
import logging
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import FileResponse, HTMLResponse
from pydantic import BaseModel, StrictInt
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

from graspstate.data.store import Dataset
from graspstate.errors import InputError
from graspstate.web.survey_store import (
    AlreadySubmitted,
    bind_trials,
    open_db,
    record_submission,
    shown_db,
    survey_results,
    survey_trial_keys,
)

log = logging.getLogger(__name__)


class Submission(BaseModel):
    participant: str
    # strict: JSON true, 1.0 or "1" is not an answer (lax parsing stored true as appropriate)
    answers: dict[str, StrictInt]


def survey_trials(ds: Dataset, selection: list[str] | None = None) -> list[tuple[str, str]]:
    """The trials shown: ``selection`` ("obj/tid" or "obj"; surrounding spaces and empty items
    ignored), default every trial with video."""
    keys = [(o, t) for o in ds.objects() for t in ds.trial_ids(o)
            if (ds.trial_dir(o, t) / "camera.mp4").is_file()]
    selection = [item.strip() for item in selection or () if item.strip()]
    if selection:
        chosen = []
        for item in selection:
            obj, _, tid = item.partition("/")
            match = [k for k in keys if k[0] == obj and (not tid or k[1] == tid)]
            if not match:
                raise InputError("no trial with a camera video matches", file=ds.root,
                                 field="trials", value=item)
            chosen.extend(m for m in match if m not in chosen)
        keys = chosen
    if not keys:
        raise InputError("no trial with a camera video to show", file=ds.root)
    return keys


def create_app(dataset: str | Path, db: str | Path, selection: list[str] | None = None,
               seed: int = 0) -> FastAPI:
    ds = Dataset(dataset)
    trials = survey_trials(ds, selection)
    allowed = set(trials)
    engine = open_db(db)
    try:
        bind_trials(engine, trials, db)  # one database, one survey
    except InputError:
        _refuse_missing_videos(ds, engine, db)  # the likelier cause when serving again
        raise
    rng = np.random.default_rng(seed)
    # no /docs or /openapi.json: participants on the LAN get the questionnaire only
    app = FastAPI(title="graspstate survey", docs_url=None, redoc_url=None, openapi_url=None)

    @app.get("/", response_class=HTMLResponse)
    def page() -> str:
        order = [trials[i] for i in rng.permutation(len(trials))]
        return _page(order)

    @app.api_route("/video/{obj}/{trial_id}", methods=["GET", "HEAD"])  # HEAD: size probes
    def video(obj: str, trial_id: str) -> FileResponse:
        if (obj, trial_id) not in allowed:
            raise HTTPException(404, "no such trial in this survey")
        path = ds.trial_dir(obj, trial_id) / "camera.mp4"
        if not path.is_file():  # removed since the server started (FileResponse: a 500)
            log.warning("survey video missing: %s", path)
            raise HTTPException(404, f"the video of {obj}/{trial_id} is missing on the server")
        return FileResponse(path, media_type="video/mp4")

    @app.post("/api/submit")
    def submit(body: Submission) -> dict[str, Any]:
        answers = {}
        for key, state in body.answers.items():
            obj, _, tid = key.partition("/")
            answers[(obj, tid)] = state
        try:
            pid = record_submission(engine, body.participant, answers, allowed)
        except AlreadySubmitted as exc:
            raise HTTPException(409, str(exc)) from None
        except InputError as exc:
            raise HTTPException(422, str(exc)) from None
        except (OperationalError, PoolTimeout) as exc:  # locked, share gone, server down
            log.warning("survey answers of %r not saved: %s", body.participant,
                        str(getattr(exc, "orig", None) or exc).splitlines()[0])
            raise HTTPException(503, "the survey database cannot be written right now "
                                "(nothing was stored); please try again in a moment") from None
        return {"participant_id": pid, "answers": len(answers)}

    @app.get("/api/results")
    def results(request: Request) -> dict[str, Any]:
        if not _is_local(request):
            raise HTTPException(403, "the results are shown on the survey's own machine only "
                                "(graspstate survey report)")
        return survey_results(engine)

    return app


def _refuse_missing_videos(ds: Dataset, engine: Any, db: str | Path) -> None:
    """InputError naming the first missing camera video of this database's survey trials."""
    bound = survey_trial_keys(engine)
    missing = sorted(k for k in bound if not (ds.trial_dir(*k) / "camera.mp4").is_file())
    if missing:
        obj, tid = missing[0]
        raise InputError(f"missing: the camera video of {obj}/{tid}, one of the {len(bound)} "
                         f"trials of the survey in {shown_db(db)} ({len(missing)} missing); "
                         "restore it to go on with that survey, or give a new --db for a new "
                         "one", file=ds.trial_dir(obj, tid) / "camera.mp4")


def _is_local(request: Request) -> bool:
    """Whether the request comes from the server's own machine (a loopback address)."""
    host = request.client.host if request.client else ""
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        return False
    mapped = getattr(addr, "ipv4_mapped", None)  # ::ffff:127.0.0.1 on a dual-stack socket
    return (mapped or addr).is_loopback


def _page(order: list[tuple[str, str]]) -> str:
    items = []
    for i, (obj, tid) in enumerate(order, 1):
        key = html.escape(f"{obj}/{tid}")
        radios = "".join(
            f'<label><input type="radio" name="{key}" value="{v}" required> {label}</label> '
            for v, label in ((0, "Sliding"), (1, "Appropriate"), (2, "Excessive")))
        items.append(f'<section><h2>Video {i} of {len(order)}</h2><video src="/video/{key}" '
                     f'controls muted playsinline width="480"></video>'
                     f'<p>How firmly is the object held?</p><p>{radios}</p></section>')
    return f"""<!doctype html><html lang="en"><head><meta charset="utf-8">
<title>Grasp survey</title><style>body{{font-family:sans-serif;max-width:720px;margin:auto}}
section{{border-bottom:1px solid #ccc;padding:1em 0}}</style></head><body>
<h1>How is the robot holding the object?</h1>
<p>For each video choose: <b>Sliding</b> (too loose, it could slip), <b>Appropriate</b> (held
securely, looks undamaged) or <b>Excessive</b> (squeezed so it dents or loses its shape).</p>
<form id="f" autocomplete="off">
<p><label>Your name or code: <input name="participant" required></label></p>
{''.join(items)}<button type="submit">Submit</button></form><p id="done" role="status"></p>
<script>
function reason(detail) {{  // the API's message: a string, or FastAPI's list of field errors
  if (typeof detail === 'string') return detail;
  if (Array.isArray(detail)) return detail.map(
    (d) => (d.loc || []).slice(1).join(' ') + ': ' + d.msg).join('; ');
  return JSON.stringify(detail);
}}
document.getElementById('f').addEventListener('submit', async (e) => {{
  e.preventDefault();
  const form = e.target; const done = document.getElementById('done');
  const data = new FormData(form); const answers = {{}};
  for (const [k, v] of data.entries()) if (k !== 'participant') answers[k] = Number(v);
  const body = JSON.stringify({{participant: data.get('participant'), answers}});
  const button = form.querySelector('button'); button.disabled = true;
  let r;
  try {{
    r = await fetch('/api/submit', {{method: 'POST',
      headers: {{'Content-Type': 'application/json'}}, body}});
  }} catch (err) {{
    button.disabled = false;
    done.textContent = 'Could not reach the survey server; please try again.';
    return;
  }}
  if (r.ok) {{  // cleared, so the next person at this browser starts blank
    form.reset();
    done.textContent = 'Thank you! Your answers are saved. (Next participant: reload the page.)';
    return;
  }}
  button.disabled = false;
  let text;
  try {{ text = reason((await r.json()).detail); }} catch (err) {{ text = r.statusText; }}
  done.textContent = 'Not saved: ' + text;
}});
</script></body></html>"""
