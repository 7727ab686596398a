"""FastAPI survey app: one page with every trial video and three choices per video.

Routes: ``GET /`` the questionnaire (trial order shuffled per page load, so order does not
bias the answers), ``GET /video/{object}/{trial_id}`` the trial's camera video,
``POST /api/submit`` a JSON body ``{"participant": str, "answers": {"obj/tid": 0|1|2}}``
answering every trial with a JSON integer (``true``, ``1.0`` or ``"1"`` is a 422; 422 naming
the missing ones; 409 when that participant, by
:func:`~graspstate.web.survey_store.name_key`, already submitted other answers; 503 when the
database cannot be written, nothing stored), answered ``{"participant_id": int, "answers":
int, "already_recorded": bool}``: ``already_recorded`` is true, and nothing is stored again,
when that participant's stored submission holds exactly these answers (a retry after the
reply was lost), ``GET /api/results`` the tallies, to the server's own machine only (403 from
other machines: live tallies would show participants how others rated). No API console
(``/docs``, ``/openapi.json``) is served.

The page keeps the answers being given (and the name) in the browser's ``localStorage`` under
a key of this survey (:func:`draft_key`: its database and trials), restores them when the page
is loaded again (a reload, a closed tab) and removes them once the server has them, so the
next participant at the browser starts blank; its "New participant" button removes them too
(for answers someone left unsent). When no reply comes (network error, 30 s
timeout) it keeps the answers, enables Submit again and says that they may have been saved
and that submitting them again is safe.
"""

from __future__ import annotations

import hashlib
import html
import ipaddress
import json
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
    db_url,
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


def draft_key(db: str | Path, trials: list[tuple[str, str]]) -> str:
    """The page's ``localStorage`` key for a participant's unsent answers: one per survey (its
    database, password hidden, and its set of trials), so a draft is never restored into
    another survey's page; the same across page loads and server restarts."""
    ident = json.dumps([shown_db(db_url(db)), sorted(trials)])
    return "graspstate-survey-draft:" + hashlib.sha256(ident.encode()).hexdigest()[:20]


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
    draft = draft_key(db, trials)
    # no /docs or /openapi.json: participants on the LAN get the questionnaire only
    app = FastAPI(title="graspstate survey", docs_url=None, redoc_url=None, openapi_url=None)

    @app.get("/", response_class=HTMLResponse)
    def page() -> str:
        order = [trials[i] for i in rng.permutation(len(trials))]
        return _page(order, draft)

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
            recorded = record_submission(engine, body.participant, answers, allowed)
        except AlreadySubmitted as exc:
            raise HTTPException(409, str(exc)) from None
        except InputError as exc:
            raise HTTPException(422, str(exc)) from None
        except (OperationalError, PoolTimeout) as exc:  # locked, share gone, server down
            log.warning("survey answers of %r not saved: %s", body.participant,
                        str(getattr(exc, "orig", None) or exc).splitlines()[0])
            raise HTTPException(503, "the survey database cannot be written right now "
                                "(nothing was stored); please try again in a moment") from None
        if recorded.already_recorded:
            log.info("survey answers of %r were stored already (a retry)", body.participant)
        return {"participant_id": recorded.participant_id, "answers": len(answers),
                "already_recorded": recorded.already_recorded}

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


def _page(order: list[tuple[str, str]], draft: str) -> str:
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
{''.join(items)}<button type="submit">Submit</button>
<button type="button" id="fresh">New participant: clear all answers</button></form>
<p id="done" role="status"></p>
<script>
const DRAFT_KEY = {json.dumps(draft)};  // this survey's unsent answers in localStorage
const form = document.getElementById('f'); const done = document.getElementById('done');
const inputs = Array.from(form.querySelectorAll('input'));
function drafts() {{  // null when the browser keeps no storage (blocked, private mode)
  try {{ return window.localStorage || null; }} catch (err) {{ return null; }}
}}
function saveDraft() {{
  const draft = {{participant: '', answers: {{}}}};
  for (const input of inputs) {{
    if (input.type === 'radio') {{ if (input.checked) draft.answers[input.name] = input.value; }}
    else if (input.name === 'participant') draft.participant = input.value;
  }}
  try {{ drafts().setItem(DRAFT_KEY, JSON.stringify(draft)); }} catch (err) {{}}
}}
function clearDraft() {{
  try {{ drafts().removeItem(DRAFT_KEY); }} catch (err) {{}}
}}
function restoreDraft() {{  // after a reload: the answers given so far on this page
  let draft = null;
  try {{ draft = JSON.parse(drafts().getItem(DRAFT_KEY)); }} catch (err) {{ return; }}
  if (!draft || typeof draft !== 'object') return;
  const answers = draft.answers && typeof draft.answers === 'object' ? draft.answers : {{}};
  let restored = false;
  for (const input of inputs) {{
    if (input.type === 'radio') {{
      if (Object.prototype.hasOwnProperty.call(answers, input.name)
          && String(answers[input.name]) === input.value) {{
        input.checked = true; restored = true;
      }}
    }} else if (input.name === 'participant' && typeof draft.participant === 'string'
               && draft.participant) {{
      input.value = draft.participant; restored = true;
    }}
  }}
  if (restored) done.textContent = 'Your answers from before the page was reloaded are '
    + 'filled in again; they are not sent yet. (Not yours? Press "New participant".)';
}}
restoreDraft();
// a participant who left without submitting leaves a draft: the next one starts afresh here
document.getElementById('fresh').addEventListener('click', () => {{
  clearDraft(); form.reset(); done.textContent = '';
  form.querySelector('button[type=submit]').disabled = false;  // after a saved submission
}});
form.addEventListener('input', saveDraft); form.addEventListener('change', saveDraft);
function reason(detail) {{  // the API's message: a string, or FastAPI's list of field errors
  if (typeof detail === 'string') return detail;
  if (Array.isArray(detail)) return detail.map(
    (d) => (d.loc || []).slice(1).join(' ') + ': ' + d.msg).join('; ');
  return JSON.stringify(detail);
}}
form.addEventListener('submit', async (e) => {{
  e.preventDefault();
  const data = new FormData(form); const answers = {{}};
  for (const [k, v] of data.entries()) if (k !== 'participant') answers[k] = Number(v);
  const body = JSON.stringify({{participant: data.get('participant'), answers}});
  const button = form.querySelector('button[type=submit]'); button.disabled = true;
  const abort = new AbortController(); const timer = setTimeout(() => abort.abort(), 30000);
  let r;
  try {{
    r = await fetch('/api/submit', {{method: 'POST',
      headers: {{'Content-Type': 'application/json'}}, body, signal: abort.signal}});
  }} catch (err) {{  // no reply: the answers may have been stored before the connection broke
    button.disabled = false;
    done.textContent = 'No reply from the survey server (network problem), so your answers '
      + 'may or may not have been saved. Please press Submit again: it is safe, answers '
      + 'that were saved already are not counted twice.';
    return;
  }} finally {{
    clearTimeout(timer);
  }}
  if (r.ok) {{  // cleared, so the next person at this browser starts blank
    let reply = {{}};
    try {{ reply = await r.json(); }} catch (err) {{}}
    clearDraft();
    form.reset();
    done.textContent = (reply && reply.already_recorded
      ? 'Thank you! Your answers had already been saved.'
      : 'Thank you! Your answers are saved.')
      + ' (Next participant: press "New participant" or reload the page.)';
    return;
  }}
  button.disabled = false;
  let text;
  try {{ text = reason((await r.json()).detail); }} catch (err) {{ text = r.statusText; }}
  done.textContent = 'Not saved: ' + text;
}});
</script></body></html>"""
