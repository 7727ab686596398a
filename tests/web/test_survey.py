"""The survey app against a real uvicorn server on 127.0.0.1, driven over HTTP."""

import contextlib
import html
import json
import re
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


@contextlib.contextmanager
def _serving(app):
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not srv.started and time.monotonic() < deadline:
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        srv.should_exit = True
        thread.join(5)


@pytest.fixture
def server(dataset, tmp_path):
    with _serving(create_app(dataset.root, tmp_path / "survey.sqlite")) as url:
        yield url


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
        assert resp.headers["content-type"] == "video/mp4"
        body = resp.read()
        assert len(body) > 100
    head = urllib.request.Request(server + "/video/rice_ball/trial_01", method="HEAD")
    with urllib.request.urlopen(head, timeout=5) as resp:  # was 405
        assert resp.status == 200 and resp.read() == b""
        assert int(resp.headers["content-length"]) == len(body)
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
    for name in ("alice", "  alice ", "ALICE", "Alice"):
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
    return _old_db(path, [(name, "2025-01-01 00:00:00", {"cup/t1": 1}) for name in names])


def _old_db(path, submissions, *, unique_names=False):
    """A database of an older graspstate (no ``name_key``): ``(name, created_at, answers)``
    rows; ``unique_names`` adds schema 2's index on the name as typed."""
    con = sqlite3.connect(path)
    with con:
        con.executescript("""
            CREATE TABLE participant (id INTEGER PRIMARY KEY, name VARCHAR(200),
                                      created_at DATETIME);
            CREATE TABLE rating (id INTEGER PRIMARY KEY, participant_id INTEGER,
                                 object VARCHAR(128), trial_id VARCHAR(128), state INTEGER,
                                 UNIQUE (participant_id, object, trial_id));""")
        if unique_names:
            con.execute("CREATE UNIQUE INDEX ix_participant_name ON participant (name)")
        for pid, (name, created, answers) in enumerate(submissions, 1):
            con.execute("INSERT INTO participant VALUES (?, ?, ?)", (pid, name, created))
            for key, state in answers.items():
                obj, tid = key.split("/")
                con.execute("INSERT INTO rating (participant_id, object, trial_id, state) "
                            "VALUES (?, ?, ?, ?)", (pid, obj, tid, state))
    con.close()
    return path


def _indexes(path):
    con = sqlite3.connect(path)
    try:
        return {row[1] for row in con.execute("PRAGMA index_list(participant)")}
    finally:
        con.close()


def test_a_database_from_before_unique_names_is_upgraded_in_place(tmp_path):
    old = _schema_1_db(tmp_path / "old.sqlite", ["alice"])
    engine = open_db(old)
    assert "ix_participant_name_key" in _indexes(old)  # the stored names allow it
    for name in ("alice", "ALICE", " Alice "):
        with pytest.raises(AlreadySubmitted, match="alice"):
            record_submission(engine, name, {("cup", "t1"): 2}, {("cup", "t1")})
    assert record_submission(engine, "bob", {("cup", "t1"): 2}, {("cup", "t1")}) == (2, False)
    results = survey_results(open_db(old, create=False))
    assert (results["participants"], results["repeat_submissions"]) == (2, 0)
    doubled = _schema_1_db(tmp_path / "doubled.sqlite", ["alice", "bob", "Bob "])
    engine = open_db(doubled)  # opens: the repeats are old data, kept as they are
    assert "ix_participant_name_key" not in _indexes(doubled)
    with pytest.raises(AlreadySubmitted, match="bob"):
        record_submission(engine, "BOB", {("cup", "t1"): 2}, {("cup", "t1")})
    results = survey_results(open_db(doubled, create=False))
    assert results["participants"] == 2 and results["submissions"] == 3
    assert (results["repeat_submissions"], results["repeat_names"]) == (1, ["Bob "])
    assert results["trials"][0]["responses"] == 2


def test_schema_2_names_are_matched_case_insensitively_after_the_upgrade(tmp_path):
    db = _old_db(tmp_path / "v2.sqlite", [("Alice", "2025-01-01 00:00:00", {"cup/t1": 1})],
                 unique_names=True)
    engine = open_db(db)
    with pytest.raises(AlreadySubmitted, match="'Alice'"):
        record_submission(engine, "alice", {("cup", "t1"): 2}, {("cup", "t1")})
    assert "ix_participant_name_key" in _indexes(db)
    fresh = open_db(tmp_path / "new.sqlite")
    assert "ix_participant_name_key" in _indexes(tmp_path / "new.sqlite")
    record_submission(fresh, "Straße", {("cup", "t1"): 1}, {("cup", "t1")})
    with pytest.raises(AlreadySubmitted):  # case folding, not just lower-casing
        record_submission(fresh, "STRASSE", {("cup", "t1"): 2}, {("cup", "t1")})
    with pytest.raises(InputError, match="at most 200"):
        record_submission(fresh, "x" * 201, {("cup", "t1"): 1}, {("cup", "t1")})


def test_an_old_database_with_repeats_serves_and_reports_latest_answers(dataset, tmp_path,
                                                                        capsys):
    rb1, rb2, sw1, sw2 = KEYS
    db = _old_db(tmp_path / "old.sqlite", [
        # the old page let alice answer in two goes and then change one answer
        ("alice", "2025-01-01 10:00:00", {rb1: 0, rb2: 1}),
        ("Alice", "2025-01-01 10:05:00", {sw1: 1, sw2: 2}),
        ("alice ", "2025-01-01 10:09:00", {rb1: 1}),
        ("bob", "2025-01-01 11:00:00", dict.fromkeys(KEYS, 2)),
    ])
    with _serving(create_app(dataset.root, db)) as url:
        for name in ("alice", "ALICE", "Bob"):
            with pytest.raises(urllib.error.HTTPError) as exc:
                _post(url + "/api/submit", {"participant": name,
                                            "answers": dict.fromkeys(KEYS, 1)})
            assert exc.value.code == 409 and "already submitted" in exc.value.read().decode()
        assert _post(url + "/api/submit", {"participant": "carol",
                                           "answers": dict.fromkeys(KEYS, 1)})
        with pytest.raises(urllib.error.HTTPError) as exc:
            _post(url + "/api/submit", {"participant": " CAROL", "answers": dict.fromkeys(
                KEYS, 0)})
        assert exc.value.code == 409
        results = _results(url)
    assert results["participants"] == 3 and results["submissions"] == 5
    assert results["repeat_submissions"] == 2 and results["repeat_names"] == ["alice "]
    assert results["superseded_answers"] == 1 and "latest answer" in results["counting"]
    by_key = {f"{t['object']}/{t['trial_id']}": t["counts"] for t in results["trials"]}
    # alice's latest rice_ball/trial_01 answer (appropriate) replaces her first (sliding)
    assert by_key[rb1] == {"sliding": 0, "appropriate": 2, "excessive": 1}
    assert by_key[sw2] == {"sliding": 0, "appropriate": 1, "excessive": 2}
    assert all(sum(c.values()) == 3 for c in by_key.values())  # one answer per person
    png = tmp_path / "old.png"
    assert main(["survey", "report", "--db", str(db), "--json", "--png", str(png)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["trials"] == results["trials"] and report["repeat_submissions"] == 2
    assert png.stat().st_size > 1000
    assert main(["survey", "report", "--db", str(db)]) == 0
    text = capsys.readouterr().out
    assert "3 participants" in text and "2 repeated submission(s)" in text


def _error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def test_a_file_that_is_not_a_database_is_an_input_error(dataset, tmp_path, capsys):
    junk = tmp_path / "notes.sqlite"
    junk.write_text("not a database\n")
    for argv in (["survey", "report", "--db", str(junk)],
                 ["survey", "serve", str(dataset.root), "--db", str(junk)],
                 ["survey", "serve", str(dataset.root), "--db",
                  str(tmp_path / "no_such_folder" / "s.sqlite")]):
        assert main(argv) == 2, argv
        assert "cannot open the survey database" in _error_line(capsys)
    assert junk.read_text() == "not a database\n"
    assert not (tmp_path / "no_such_folder").exists()


def test_serve_options_are_checked_by_the_parser(dataset, tmp_path, capsys):
    for option, value in (("--seed", "-1"), ("--port", "70000"), ("--port", "0"), ("--port", "x")):
        with pytest.raises(SystemExit) as exc:
            main(["survey", "serve", str(dataset.root), "--db", str(tmp_path / "s.sqlite"),
                  option, value])
        assert exc.value.code == 2
        assert f"argument {option}: must be" in capsys.readouterr().err
    assert not (tmp_path / "s.sqlite").exists()


def test_serve_on_a_busy_port_is_an_input_error_and_creates_no_database(dataset, tmp_path,
                                                                          capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code = main(["survey", "serve", str(dataset.root), "--db", str(tmp_path / "s.sqlite"),
                     "--port", str(port)])
    assert code == 2
    err = _error_line(capsys)
    assert f"--port={port}" in err and "cannot listen on" in err
    assert not (tmp_path / "s.sqlite").exists()
    code = main(["survey", "serve", str(dataset.root), "--db", str(tmp_path / "s.sqlite"),
                 "--host", "no-such-host.invalid"])
    assert code == 2 and "--host='no-such-host.invalid'" in _error_line(capsys)


def test_report_png_into_a_folder_is_an_input_error(tmp_path, capsys):
    db = tmp_path / "s.sqlite"
    record_submission(open_db(db), "ann", {("cup", "t1"): 1}, {("cup", "t1")})
    assert main(["survey", "report", "--db", str(db), "--png", str(tmp_path), "--json"]) == 2
    err = _error_line(capsys)
    assert "--png" in err and str(tmp_path) in err


def test_trial_selection_may_have_spaces_after_the_commas(dataset):
    from graspstate.web.survey_app import survey_trials

    assert survey_trials(dataset, ["sandwich/trial_02", " rice_ball", ""]) == [
        ("sandwich", "trial_02"), ("rice_ball", "trial_01"), ("rice_ball", "trial_02")]


def test_a_name_with_control_characters_is_refused(tmp_path):
    engine = open_db(tmp_path / "s.sqlite")
    for name in ("eve\x00", "a\nb", "x\x1b[31m"):
        with pytest.raises(InputError, match="control characters"):
            record_submission(engine, name, {("cup", "t1"): 1}, {("cup", "t1")})
    assert survey_results(engine)["participants"] == 0


@pytest.mark.postgres
def test_the_survey_on_postgresql(dataset, postgres_url, capsys):
    """A plain ``postgresql://`` URL (SQLAlchemy 2.1 would pick psycopg 3, not installed):
    concurrent submissions, a repeat, a name PostgreSQL cannot store, the report; errors
    never show the password."""
    import uuid

    import sqlalchemy

    schema = f"survey_{uuid.uuid4().hex[:12]}"
    base = postgres_url.replace("postgresql://", "postgresql+psycopg2://", 1)
    admin = sqlalchemy.create_engine(base)
    with admin.begin() as conn:
        conn.execute(sqlalchemy.text(f"CREATE SCHEMA {schema}"))
    url = f"{postgres_url}?options=-csearch_path%3D{schema}"
    password = postgres_url.split("://", 1)[1].split("@", 1)[0].split(":", 1)[1]
    try:
        assert main(["survey", "report", "--db", url]) == 2
        err = _error_line(capsys)
        assert "not a survey database" in err and password not in err and "***" in err
        with _serving(create_app(dataset.root, url)) as server:
            codes: list[int] = []

            again: list[bool] = []

            def submit(name: str, state: int) -> None:
                answers = {**dict.fromkeys(KEYS, 1), KEYS[0]: state}
                try:
                    again.append(_post(server + "/api/submit", {
                        "participant": name, "answers": answers})["already_recorded"])
                    codes.append(200)
                except urllib.error.HTTPError as exc:
                    codes.append(exc.code)

            # six people; "Sam" six times with three different answers (one of them stored);
            # "Ann" four times with the same answers, as a page retrying
            threads = [threading.Thread(target=submit, args=args) for args in
                       [(f"p{i}", 1) for i in range(6)] + [("Sam", i % 3) for i in range(6)]
                       + [("Ann", 2)] * 4]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            # Sam: the two with the stored answers get 200, the four others 409
            assert sorted(codes) == [200] * (6 + 2 + 4) + [409] * 4, codes
            assert again.count(False) == 8  # stored once per name, the rest already recorded
            with pytest.raises(urllib.error.HTTPError) as exc:
                _post(server + "/api/submit", {"participant": "eve\x00",
                                               "answers": dict.fromkeys(KEYS, 1)})
            assert exc.value.code == 422
            results = _results(server)
        assert results["participants"] == 8 and results["submissions"] == 8
        assert {t["responses"] for t in results["trials"]} == {8}
        assert main(["survey", "report", "--db", url, "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["trials"] == results["trials"]
        wrong = url.replace(f":{password}@", ":wrong-password@")
        assert main(["survey", "report", "--db", wrong]) == 2
        err = _error_line(capsys)
        assert "cannot open the survey database" in err and "wrong-password" not in err
    finally:
        with admin.begin() as conn:
            conn.execute(sqlalchemy.text(f"DROP SCHEMA {schema} CASCADE"))
        admin.dispose()


@pytest.mark.parametrize("state", [True, "1", 1.0])
def test_a_state_that_is_not_a_json_integer_is_refused(server, state):
    """Lax parsing stored ``true`` / ``"1"`` / ``1.0`` as 1 (appropriate) and counted it."""
    answers = {**dict.fromkeys(KEYS, 1), KEYS[0]: state}
    with pytest.raises(urllib.error.HTTPError) as exc:
        _post(server + "/api/submit", {"participant": "carol", "answers": answers})
    assert exc.value.code == 422 and KEYS[0] in exc.value.read().decode()
    assert _results(server)["participants"] == 0


_NODE_HARNESS = r"""
// The page's script in a small fake DOM: its inputs (from the served HTML), the status line,
// the Submit button, localStorage (or none: access throws, as in a browser that blocks it),
// and fetch answering from a queue: a canned reply, a network error, or the real server
// (optionally losing its reply after the server handled the request).
const script = require('fs').readFileSync(0, 'utf8');
const cfg = JSON.parse(process.argv[1]);
const realFetch = globalThis.fetch;
const listeners = {};
const done = {textContent: ''}; const button = {disabled: false}; let resets = 0;
const inputs = cfg.inputs.map((i) => ({...i, value: i.type === 'radio' ? i.value : '',
                                       checked: false}));
const form = {
  addEventListener: (type, h) => { (listeners[type] = listeners[type] || []).push(h); },
  querySelector: (sel) => (sel === 'button[type=submit]' ? button : null),
  querySelectorAll: (sel) => (sel === 'input' ? inputs.slice() : []),
  reset: () => {
    resets += 1;
    for (const i of inputs) { if (i.type === 'radio') i.checked = false; else i.value = ''; }
  },
};
const fresh = {addEventListener: (type, h) => {
  (listeners['fresh-' + type] = listeners['fresh-' + type] || []).push(h); }};
global.document = {getElementById: (id) => ({f: form, done, fresh})[id] || null};
const store = cfg.storage === null ? null : new Map(Object.entries(cfg.storage));
const storage = store && {getItem: (k) => (store.has(k) ? store.get(k) : null),
                          setItem: (k, v) => { store.set(k, String(v)); },
                          removeItem: (k) => { store.delete(k); }};
global.window = globalThis;
Object.defineProperty(globalThis, 'localStorage', {configurable: true, get() {
  if (!storage) throw new Error('SecurityError: the operation is insecure');
  return storage;
}});
global.FormData = class {
  constructor() {
    this.items = inputs.filter((i) => i.type !== 'radio' || i.checked)
      .map((i) => [i.name, i.value]);
  }
  entries() { return this.items[Symbol.iterator](); }
  get(name) { const hit = this.items.find(([k]) => k === name); return hit ? hit[1] : null; }
};
const sent = []; const replies = cfg.replies.slice();
global.fetch = async (url, opts) => {
  sent.push(JSON.parse(opts.body));
  const reply = replies.shift();
  if (reply.error) throw new TypeError(reply.error);
  if (reply.server) {
    const real = await realFetch(cfg.base + url, opts);
    if (reply.lose) { await real.text(); throw new TypeError('Failed to fetch'); }
    return real;
  }
  return {ok: reply.status < 300, status: reply.status, statusText: 'status ' + reply.status,
          json: async () => reply.payload};
};
function snapshot() {
  const answers = {}; let participant = null;
  for (const i of inputs) {
    if (i.type === 'radio') { if (i.checked) answers[i.name] = i.value; }
    else if (i.name === 'participant') participant = i.value;
  }
  return {text: done.textContent, disabled: button.disabled, resets, participant, answers,
          storage: store && Object.fromEntries(store), sent: sent.slice()};
}
(async () => {
  eval(script);
  const shots = [snapshot()];
  for (const step of cfg.steps) {
    if (step === 'submit') {
      for (const h of listeners.submit || []) await h({preventDefault() {}, target: form});
    } else if (step === 'fresh') {  // the "New participant" button
      for (const h of listeners['fresh-click'] || []) h({type: 'click'});
    } else {  // the participant types a name or picks a rating: input, then change, bubble
      const [name, value] = step;
      const target = inputs.find((i) => i.name === name
                                 && (i.type !== 'radio' || i.value === String(value)));
      if (target.type === 'radio') {
        for (const i of inputs) if (i.name === name) i.checked = false;
        target.checked = true;
      } else target.value = value;
      for (const type of ['input', 'change'])
        for (const h of listeners[type] || []) h({type, target});
    }
    shots.push(snapshot());
  }
  console.log(JSON.stringify(shots));
})();
"""


def _page_inputs(page: str) -> list[dict]:
    inputs = []
    for attrs in re.findall(r"<input ([^>]*)>", page):
        attr = dict(re.findall(r'([\w-]+)="([^"]*)"', attrs))
        inputs.append({"name": html.unescape(attr["name"]), "type": attr.get("type", "text"),
                       "value": html.unescape(attr.get("value", ""))})
    return inputs


def _run_page(page: str, steps=(), replies=(), *, storage: dict | None = None,
              no_storage: bool = False, base: str | None = None) -> list[dict]:
    """Run the page's script through ``steps`` (``(input name, value)``, ``"submit"`` or
    ``"fresh"``, the New participant button),
    fetch answering from ``replies``; the state after loading and after each step."""
    import shutil
    import subprocess

    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    script = page.split("<script>", 1)[1].split("</script>", 1)[0]
    cfg = {"inputs": _page_inputs(page), "steps": list(steps), "replies": list(replies),
           "storage": None if no_storage else dict(storage or {}), "base": base}
    run = subprocess.run([node, "-e", _NODE_HARNESS, json.dumps(cfg)], input=script,
                         capture_output=True, text=True, timeout=30, check=True)
    return json.loads(run.stdout)


def _filled(answers: dict[str, int], name: str = "alice") -> list:
    return [("participant", name), *((key, state) for key, state in answers.items())]


def _page_script_outcome(page: str, status: int, payload) -> dict:
    """Fill the whole form, submit, the server answering ``status`` with ``payload``."""
    last = _run_page(page, [*_filled(dict.fromkeys(KEYS, 1)), "submit"],
                     [{"status": status, "payload": payload}])[-1]
    return {"text": last["text"], "disabled": last["disabled"], "reset": last["resets"] > 0}


@pytest.mark.parametrize(("status", "payload", "shown"), [
    (409, {"detail": "participant='alice': has already submitted"},
     "Not saved: participant='alice': has already submitted"),
    (422, {"detail": [{"loc": ["body", "answers", "a/b"], "msg": "Input should be a valid "
                       "integer"}]}, "Not saved: answers a/b: Input should be a valid integer"),
])
def test_the_page_shows_a_refusal_as_its_message_not_raw_json(server, status, payload, shown):
    with urllib.request.urlopen(server + "/", timeout=5) as resp:
        page = resp.read().decode()
    outcome = _page_script_outcome(page, status, payload)
    assert outcome == {"text": shown, "disabled": False, "reset": False}


def test_the_page_thanks_and_disables_submit_after_saving(server):
    with urllib.request.urlopen(server + "/", timeout=5) as resp:
        page = resp.read().decode()
    assert "Video 1 of 4" in page and "Video 4 of 4" in page
    outcome = _page_script_outcome(page, 200, {"participant_id": 1, "answers": 4})
    assert outcome["text"].startswith("Thank you") and outcome["disabled"] is True


def test_the_chart_keeps_its_legend_off_the_bars_and_counts_whole_people():
    import matplotlib.pyplot as plt

    from graspstate.web.survey_figure import survey_figure

    trials = [{"object": "rice_ball", "trial_id": f"t{i}",
               "counts": {"sliding": 0, "appropriate": 4 - (i == 0), "excessive": i == 0}}
              for i in range(9)]  # every bar at full height, as when all rate every trial
    fig = survey_figure({"participants": 4, "trials": trials})
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        legend = ax.get_legend().get_window_extent()
        assert not legend.overlaps(ax.get_window_extent())  # was drawn over the last bars
        assert fig.get_window_extent().contains(legend.x1 - 1, legend.y0 + 1)  # not cut off
        ticks = [t for t in ax.get_yticks() if ax.get_ylim()[0] <= t <= ax.get_ylim()[1]]
        assert ticks and all(float(t).is_integer() for t in ticks)  # was 0.5, 1.5, ...
    finally:
        plt.close(fig)


def test_one_database_is_one_survey(dataset, tmp_path):
    # serving another set of trials on a survey's database used to mix both in the report
    db = tmp_path / "s.sqlite"
    create_app(dataset.root, db, ["rice_ball"])
    create_app(dataset.root, db, ["rice_ball/trial_02", "rice_ball/trial_01"])  # same set
    with pytest.raises(InputError, match=r"survey has 2 trials, 0 of them not among these "
                                         r"and 2 of these not among them") as exc:
        create_app(dataset.root, db)                       # all four videos
    assert exc.value.field == "--db" and str(db) in str(exc.value)
    # a database from an older graspstate (no trial list) is bound by its first serve,
    # unless it holds answers to trials outside the new survey
    old = tmp_path / "old.sqlite"
    engine = open_db(old)
    record_submission(engine, "ann", {("sandwich", "trial_01"): 1}, {("sandwich", "trial_01")})
    with engine.begin() as conn:
        conn.exec_driver_sql("DROP TABLE survey_trial")
    with pytest.raises(InputError, match=r"holds answers to 1 trial\(s\) not in this survey "
                                         r"\(e\.g\. sandwich/trial_01\)"):
        create_app(dataset.root, old, ["rice_ball"])
    create_app(dataset.root, old, ["sandwich/trial_01"])
    with pytest.raises(InputError, match="one database is one survey"):
        create_app(dataset.root, old, ["sandwich"])


# --- review: a researcher's afternoon with 20 participants ---------------------------------

def _client(dataset, db, host="127.0.0.1", **kwargs):
    from fastapi.testclient import TestClient

    return TestClient(create_app(dataset.root, db, **kwargs), client=(host, 50000),
                      raise_server_exceptions=False)


def test_report_reads_a_database_from_before_surveys_recorded_their_trials(tmp_path, capsys):
    # answers collected with an older graspstate, reported after updating it: was "not a
    # survey database (no 'survey_trial' table)"
    old = _old_db(tmp_path / "old.sqlite", [("ann", "2025-01-01 10:00:00", {"cup/t1": 1}),
                                             ("ben", "2025-01-01 10:05:00", {"cup/t1": 2})])
    before = old.read_bytes()
    assert main(["survey", "report", "--db", str(old), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["participants"] == 2
    assert report["trials"][0]["counts"] == {"sliding": 0, "appropriate": 1, "excessive": 1}
    assert old.read_bytes() == before  # a report changes nothing


def test_a_video_missing_on_disk_is_a_404_and_a_restart_names_it(dataset, tmp_path):
    db = tmp_path / "s.sqlite"
    client = _client(dataset, db)
    video = dataset.trial_dir("sandwich", "trial_02") / "camera.mp4"
    video.unlink()  # e.g. moved away, or the share holding the dataset dropped out
    r = client.get("/video/sandwich/trial_02")
    assert r.status_code == 404 and "sandwich/trial_02" in r.json()["detail"]  # was 500
    # restarting the server mid-survey: the error names the missing file instead of only
    # saying the trials differ and to give a new --db (which splits the survey in two)
    with pytest.raises(InputError) as exc:
        create_app(dataset.root, db)
    assert str(video) in str(exc.value) and "missing" in str(exc.value)
    with pytest.raises(InputError, match=re.escape(str(video))):
        create_app(dataset.root, db, ["sandwich"])


def test_a_busy_database_is_a_503_with_a_message_and_nothing_half_stored(dataset, tmp_path):
    db = tmp_path / "s.sqlite"
    client = _client(dataset, f"sqlite:///{db}?timeout=0.1")
    lock = sqlite3.connect(db, isolation_level=None)
    try:  # e.g. the file opened in a DB browser, or a network share that stalls
        lock.execute("BEGIN EXCLUSIVE")
        r = client.post("/api/submit", json={"participant": "ann",
                                             "answers": dict.fromkeys(KEYS, 1)})
        assert r.status_code == 503  # was a bare 500 "Internal Server Error"
        assert "nothing was stored" in r.json()["detail"] and "try again" in r.json()["detail"]
        lock.execute("ROLLBACK")
    finally:
        lock.close()
    r = client.post("/api/submit", json={"participant": "ann", "answers": dict.fromkeys(KEYS, 1)})
    assert r.status_code == 200 and client.get("/api/results").json()["participants"] == 1


def test_a_name_no_database_can_store_is_a_422_not_a_crash(dataset, tmp_path):
    client = _client(dataset, tmp_path / "s.sqlite")
    body = {"participant": "eve\ud800", "answers": dict.fromkeys(KEYS, 1)}
    r = client.post("/api/submit", content=json.dumps(body).encode(),
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and "participant" in r.json()["detail"]  # was a 500


def test_results_and_the_api_console_are_not_served_to_participants(dataset, tmp_path):
    db = tmp_path / "s.sqlite"
    lan = _client(dataset, db, host="192.168.1.23")
    assert lan.get("/").status_code == 200
    r = lan.get("/api/results")  # live tallies would show a participant how others rated
    assert r.status_code == 403 and "survey report" in r.json()["detail"]
    for path in ("/docs", "/redoc", "/openapi.json"):
        assert lan.get(path).status_code == 404, path
    assert _client(dataset, db, host="127.0.0.1").get("/api/results").status_code == 200
    for local in ("::1", "::ffff:127.0.0.1"):
        assert _client(dataset, db, host=local).get("/api/results").status_code == 200
    assert _client(dataset, db, host="::ffff:192.168.1.23").get("/api/results").status_code \
        == 403


def test_the_report_shows_shares_finely_enough_to_check_the_90_percent_count(tmp_path,
                                                                            capsys):
    db = tmp_path / "s.sqlite"
    engine = open_db(db)
    for i in range(21):  # 19 of 21 = 90.48 %: more than 90 %, shown as "90" before
        record_submission(engine, f"p{i}", {("cup", "t1"): 1 if i < 19 else 0},
                          {("cup", "t1")})
    assert main(["survey", "report", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    assert "90.5" in out and "more than 90%: 1 of 1" in out


def test_the_next_participant_at_the_same_browser_starts_blank(server):
    with urllib.request.urlopen(server + "/", timeout=5) as resp:
        page = resp.read().decode()
    # no form-state restoring on reload (Firefox) and no name suggestions of earlier people
    assert '<form id="f" autocomplete="off">' in page
    outcome = _page_script_outcome(page, 200, {"participant_id": 1, "answers": 4})
    assert outcome["reset"] is True and outcome["disabled"] is True
    assert outcome["text"].startswith("Thank you")
    outcome = _page_script_outcome(page, 409, {"detail": "already submitted"})
    assert outcome["reset"] is False  # a refusal keeps the answers for another try


def test_the_printed_address_is_one_a_participant_can_open() -> None:
    import socket

    from graspstate.cli.commands_survey import survey_url

    assert survey_url("127.0.0.1", 8000) == "http://127.0.0.1:8000/"
    assert survey_url("::1", 8000) == "http://[::1]:8000/"          # was http://::1:8000/
    for wildcard in ("0.0.0.0", "::"):                              # was http://0.0.0.0:8000/
        assert survey_url(wildcard, 8001).startswith(f"http://{socket.gethostname()}:8001/ ")


def test_ratings_csv_has_one_row_per_counted_answer_and_matches_the_report(tmp_path, capsys):
    import csv
    from datetime import datetime

    db = tmp_path / "s.sqlite"
    engine = open_db(db)
    trials = {("cup", "t1"), ("cup", "t2")}
    record_submission(engine, "Ann", {("cup", "t1"): 1, ("cup", "t2"): 2}, trials)
    record_submission(engine, "bo", {("cup", "t1"): 1, ("cup", "t2"): 0}, trials)
    out_csv = tmp_path / "ratings.csv"
    assert main(["survey", "report", "--db", str(db), "--ratings-csv", str(out_csv),
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    with out_csv.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["participant"], r["trial_id"], r["state"], r["state_name"]) for r in rows] == [
        ("Ann", "t1", "1", "appropriate"), ("Ann", "t2", "2", "excessive"),
        ("bo", "t1", "1", "appropriate"), ("bo", "t2", "0", "sliding")]
    assert all(datetime.fromisoformat(r["submitted_at"]).tzinfo is not None for r in rows)
    for t in report["trials"]:  # the CSV holds exactly the answers the report counts
        states = [r["state_name"] for r in rows if r["trial_id"] == t["trial_id"]]
        assert {k: states.count(k) for k in t["counts"]} == t["counts"]
    assert report["ratings_csv"] == str(out_csv)
    assert main(["survey", "report", "--db", str(db), "--ratings-csv", str(tmp_path)]) == 2
    assert "--ratings-csv: is a folder" in capsys.readouterr().err


# --- a reply lost on the way back, look-alike names, a reload mid-survey --------------------

def _page(url: str) -> str:
    with urllib.request.urlopen(url + "/", timeout=5) as resp:
        return resp.read().decode()


def test_sending_the_stored_answers_again_is_a_success_and_stores_nothing(server):
    # the page's retry after its first reply was lost on the network: was a 409 telling the
    # participant "not saved" although their answers were stored
    answers = {**dict.fromkeys(KEYS, 1), KEYS[1]: 0, KEYS[3]: 2}
    first = _post(server + "/api/submit", {"participant": "Alice", "answers": answers})
    assert first == {"participant_id": 1, "answers": 4, "already_recorded": False}
    for name in ("Alice", " alice ", "ＡＬＩＣＥ"):
        again = _post(server + "/api/submit", {"participant": name, "answers": answers})
        assert again == {**first, "already_recorded": True}, name
    for other in ({**answers, KEYS[0]: 2}, dict.fromkeys(KEYS, 1)):  # other answers: refused
        with pytest.raises(urllib.error.HTTPError) as exc:
            _post(server + "/api/submit", {"participant": "alice", "answers": other})
        assert exc.value.code == 409 and "already submitted (as 'Alice')" in \
            exc.value.read().decode()
    results = _results(server)
    assert (results["participants"], results["submissions"]) == (1, 1)
    assert {t["responses"] for t in results["trials"]} == {1}


def test_a_retry_needs_the_same_trials_and_ratings_as_the_one_stored_submission(tmp_path):
    t1, t2 = ("cup", "t1"), ("cup", "t2")
    engine = open_db(tmp_path / "s.sqlite")
    first = record_submission(engine, "ann", {t1: 1, t2: 0}, {t1, t2})
    again = record_submission(engine, "Ann", {t2: 0, t1: 1}, {t1, t2})  # was AlreadySubmitted
    assert (first, again) == ((1, False), (1, True))
    with pytest.raises(AlreadySubmitted, match="other answers"):
        record_submission(engine, "ann", {t1: 1, t2: 1}, {t1, t2})
    with pytest.raises(AlreadySubmitted):  # the stored submission answered more trials
        record_submission(engine, "ann", {t1: 1}, {t1})
    assert survey_results(engine)["submissions"] == 1
    # an older graspstate's submissions: a partial one, or several under one name, are never
    # "these answers" (its repeats are merged in the report, but not a retry of this page)
    old = open_db(_old_db(tmp_path / "old.sqlite", [
        ("bo", "2025-01-01 10:00:00", {"cup/t1": 1}),
        ("cy", "2025-01-01 10:00:00", {"cup/t1": 1, "cup/t2": 0}),
        ("Cy", "2025-01-01 10:05:00", {"cup/t1": 1, "cup/t2": 0})]))
    for name in ("bo", "cy"):
        with pytest.raises(AlreadySubmitted):
            record_submission(old, name, {t1: 1, t2: 0}, {t1, t2})
    assert record_submission(old, "bo", {t1: 1}, {t1}) == (1, True)
    assert survey_results(old)["submissions"] == 3


def test_the_same_answers_sent_at_once_several_times_are_stored_once(server):
    # a double click or a browser retrying while the first request is still being handled
    replies: list[dict] = []
    codes: list[int] = []

    def submit() -> None:
        try:
            replies.append(_post(server + "/api/submit", {"participant": "dan",
                                                          "answers": dict.fromkeys(KEYS, 2)}))
        except urllib.error.HTTPError as exc:
            codes.append(exc.code)

    threads = [threading.Thread(target=submit) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert codes == [] and len(replies) == 6  # was five 409s
    assert sorted(r["already_recorded"] for r in replies) == [False] + [True] * 5
    assert {r["participant_id"] for r in replies} == {1}
    assert _results(server)["submissions"] == 1


def test_the_page_tells_that_a_submission_without_reply_may_be_saved_and_is_safe_to_retry(
        server):
    page = _page(server)
    shots = _run_page(page, [*_filled(dict.fromkeys(KEYS, 1)), "submit"],
                      [{"error": "Failed to fetch"}])
    last = shots[-1]
    # was "Could not reach the survey server; please try again."
    assert "may or may not have been saved" in last["text"] and "safe" in last["text"]
    assert last["disabled"] is False and last["resets"] == 0
    assert last["answers"] == {k: "1" for k in KEYS} and last["participant"] == "alice"


def test_a_reply_lost_after_saving_then_a_retry_thanks_the_participant(server):
    page = _page(server)
    shots = _run_page(page, [*_filled(dict.fromkeys(KEYS, 0), "Erin"), "submit", "submit"],
                      [{"server": True, "lose": True}, {"server": True}], base=server)
    lost, retried = shots[-2], shots[-1]
    assert "may or may not have been saved" in lost["text"] and lost["disabled"] is False
    assert lost["sent"][0] == {"participant": "Erin", "answers": dict.fromkeys(KEYS, 0)}
    assert retried["sent"][1] == lost["sent"][0]
    # was "Not saved: participant='Erin': has already submitted ..."
    assert retried["text"].startswith("Thank you! Your answers had already been saved.")
    assert retried["disabled"] is True and retried["resets"] == 1 and retried["storage"] == {}
    results = _results(server)
    assert (results["participants"], results["submissions"]) == (1, 1)


def test_look_alike_spellings_of_a_name_are_one_participant():
    from graspstate.web.survey_store import name_key

    for a, b in (("Ａｌｉｃｅ", "Alice"), ("ﬁona", "fiona"), ("Alice  Smith", "alice smith"),
                 ("Alice\u00a0Smith", "Alice Smith"), ("Ａｌｉｃｅ\u3000Ｓｍｉｔｈ", "alice smith"),
                 (" Straße ", "STRASSE"), ("Zoë", "Zoe\u0308"), ("Ⅻ", "xii")):
        assert name_key(a) == name_key(b), (a, b)
    for a, b in (("Alice", "Alicia"), ("Alice Smith", "AliceSmith"), ("Zoë", "Zoe")):
        assert name_key(a) != name_key(b), (a, b)


def test_a_look_alike_name_cannot_submit_twice(server):
    for first, second in (("Ａｌｉｃｅ", "Alice"), ("ﬁona", "fiona"),
                          ("Bea  Smith", "bea smith")):
        _post(server + "/api/submit", {"participant": first, "answers": dict.fromkeys(KEYS, 1)})
        with pytest.raises(urllib.error.HTTPError) as exc:  # was stored as a second person
            _post(server + "/api/submit", {"participant": second,
                                           "answers": dict.fromkeys(KEYS, 0)})
        assert exc.value.code == 409 and repr(first) in exc.value.read().decode()
    assert _results(server)["participants"] == 3


def test_a_name_whose_normalised_key_overflows_its_column_is_refused(tmp_path):
    engine = open_db(tmp_path / "s.sqlite")
    with pytest.raises(InputError, match="too long once normalised"):  # 40 letters, 720 keyed
        record_submission(engine, "\ufdfa" * 40, {("cup", "t1"): 1}, {("cup", "t1")})
    assert survey_results(engine)["submissions"] == 0


def _schema_3_db(path, submissions):
    """A database of the previous graspstate: ``name_key`` as it computed it (stripped and
    case folded only) under the unique index ``ix_participant_name_key``."""
    _old_db(path, submissions)
    con = sqlite3.connect(path)
    with con:
        con.execute("ALTER TABLE participant ADD COLUMN name_key VARCHAR(600)")
        for pid, name in con.execute("SELECT id, name FROM participant").fetchall():
            con.execute("UPDATE participant SET name_key = ? WHERE id = ?",
                        (name.strip().casefold(), pid))
        con.execute("CREATE UNIQUE INDEX ix_participant_name_key ON participant (name_key)")
    con.close()
    return path


def _keys(path):
    con = sqlite3.connect(path)
    try:
        return dict(con.execute("SELECT name, name_key FROM participant").fetchall())
    finally:
        con.close()


def test_a_database_of_the_previous_version_gets_its_name_keys_recomputed(tmp_path):
    db = _schema_3_db(tmp_path / "v3.sqlite", [
        ("Ａｌｉｃｅ", "2025-01-01 10:00:00", {"cup/t1": 1}),
        ("ﬁona", "2025-01-01 10:01:00", {"cup/t1": 0}),
        ("bob", "2025-01-01 10:02:00", {"cup/t1": 2})])
    engine = open_db(db)
    assert _keys(db) == {"Ａｌｉｃｅ": "alice", "ﬁona": "fiona", "bob": "bob"}
    assert "ix_participant_name_key" in _indexes(db)  # kept: the new keys are still unique
    for name, shown in (("alice", "'Ａｌｉｃｅ'"), ("FIONA", "'ﬁona'")):
        with pytest.raises(AlreadySubmitted, match=shown):  # were accepted as new people
            record_submission(engine, name, {("cup", "t1"): 2}, {("cup", "t1")})
    assert record_submission(engine, "fiona", {("cup", "t1"): 0}, {("cup", "t1")}) == (2, True)
    assert record_submission(engine, "Ｃａｒｏｌ", {("cup", "t1"): 1},
                             {("cup", "t1")}).already_recorded is False
    before = db.read_bytes()
    open_db(db)  # once recomputed, opening again rewrites nothing
    assert db.read_bytes() == before
    assert survey_results(open_db(db, create=False))["participants"] == 4


def test_previous_version_submissions_that_now_share_a_key_open_and_count_once(tmp_path,
                                                                               capsys):
    # the previous rule told "Alice" and "Ａｌｉｃｅ" apart: both submitted
    db = _schema_3_db(tmp_path / "v3.sqlite", [
        ("Alice", "2025-01-01 10:00:00", {"cup/t1": 0, "cup/t2": 1}),
        ("Ａｌｉｃｅ", "2025-01-01 10:05:00", {"cup/t1": 1, "cup/t2": 1}),
        ("bob", "2025-01-01 10:09:00", {"cup/t1": 2, "cup/t2": 2})])
    before = db.read_bytes()
    assert main(["survey", "report", "--db", str(db), "--json"]) == 0  # read only, new rule
    report = json.loads(capsys.readouterr().out)
    assert db.read_bytes() == before
    assert report["participants"] == 2 and report["submissions"] == 3  # were 3 participants
    assert (report["repeat_submissions"], report["repeat_names"]) == (1, ["Ａｌｉｃｅ"])
    assert report["trials"][0]["counts"] == {"sliding": 0, "appropriate": 1, "excessive": 1}
    engine = open_db(db)  # the keys now coincide: opens, without the unique index
    assert set(_keys(db).values()) == {"alice", "bob"}
    assert "ix_participant_name_key" not in _indexes(db)
    for name in ("alice", "ａｌｉｃｅ"):
        with pytest.raises(AlreadySubmitted):
            record_submission(engine, name, {("cup", "t1"): 1, ("cup", "t2"): 1},
                              {("cup", "t1"), ("cup", "t2")})
    assert survey_results(engine) == report


def _draft_key(page: str) -> str:
    match = re.search(r'const DRAFT_KEY = "(graspstate-survey-draft:[0-9a-f]+)";', page)
    assert match, "the page names no localStorage key for its drafts"
    return match.group(1)


def test_the_page_keeps_unsent_answers_across_a_reload_and_forgets_them_once_saved(server):
    page = _page(server)
    shots = _run_page(page, [("participant", "Gus"), (KEYS[0], 0), (KEYS[2], 2), (KEYS[2], 1)])
    assert len(shots[-1]["storage"]) == 1, "nothing kept in localStorage"  # was nothing
    key = _draft_key(page)
    saved = json.loads(shots[-1]["storage"][key])
    assert saved == {"participant": "Gus", "answers": {KEYS[0]: "0", KEYS[2]: "1"}}
    assert json.loads(shots[1]["storage"][key]) == {"participant": "Gus", "answers": {}}
    # the reload: another page (its own trial order), the same survey, the same key
    again = _page(server)
    assert _draft_key(again) == key and again != page
    rest = [(KEYS[1], 2), (KEYS[3], 0), "submit"]
    shots = _run_page(again, rest, [{"server": True}], storage=shots[-1]["storage"],
                      base=server)
    loaded = shots[0]
    assert loaded["participant"] == "Gus" and loaded["answers"] == {KEYS[0]: "0",
                                                                    KEYS[2]: "1"}
    assert "filled in again" in loaded["text"]
    assert json.loads(shots[2]["storage"][key])["answers"] == {
        KEYS[0]: "0", KEYS[1]: "2", KEYS[2]: "1", KEYS[3]: "0"}
    done = shots[-1]
    assert done["sent"] == [{"participant": "Gus", "answers": {
        KEYS[0]: 0, KEYS[1]: 2, KEYS[2]: 1, KEYS[3]: 0}}]
    assert done["text"].startswith("Thank you! Your answers are saved.")
    assert done["storage"] == {} and done["resets"] == 1  # the next participant starts blank
    assert done["participant"] == "" and done["answers"] == {}
    assert _results(server)["participants"] == 1
    blank = _run_page(_page(server), storage=done["storage"])[0]
    assert blank["participant"] == "" and blank["answers"] == {} and blank["text"] == ""


def test_new_participant_clears_a_draft_left_by_someone_else(server):
    """A participant who leaves without submitting leaves their answers in the browser; the
    next one at that machine must be able to start blank, not rate on top of them."""
    page = _page(server)
    left = _run_page(page, [("participant", "Hal"), (KEYS[0], 2)])[-1]["storage"]
    shots = _run_page(page, ["fresh", ("participant", "Ivy")], storage=left)
    assert shots[0]["participant"] == "Hal" and 'New participant' in shots[0]["text"]
    cleared = shots[1]
    assert cleared["participant"] == "" and cleared["answers"] == {} and cleared["text"] == ""
    assert cleared["storage"] == {} and cleared["resets"] == 1
    assert json.loads(shots[2]["storage"][_draft_key(page)]) == {"participant": "Ivy",
                                                                 "answers": {}}


def test_a_refused_or_unanswered_submission_keeps_the_draft(server):
    page = _page(server)
    key = _draft_key(page)
    for reply in ({"status": 409, "payload": {"detail": "has already submitted"}},
                  {"error": "Failed to fetch"}):
        last = _run_page(page, [*_filled(dict.fromkeys(KEYS, 1)), "submit"], [reply])[-1]
        assert last["resets"] == 0 and json.loads(last["storage"][key]) == {
            "participant": "alice", "answers": dict.fromkeys(KEYS, "1")}


def test_the_page_works_without_storage_and_ignores_a_broken_or_foreign_draft(server):
    page = _page(server)
    key = _draft_key(page)
    steps = [*_filled(dict.fromkeys(KEYS, 1)), "submit"]
    ok = [{"status": 200, "payload": {"participant_id": 1, "answers": 4,
                                      "already_recorded": False}}]
    last = _run_page(page, steps, ok, no_storage=True)[-1]  # blocked storage: no draft
    assert last["text"].startswith("Thank you") and last["storage"] is None
    other = {"graspstate-survey-draft:0123": json.dumps({"participant": "Zed",
                                                         "answers": {KEYS[0]: "2"}})}
    for storage in ({key: "{not json"}, {key: "null"}, {key: '"text"'}, other):
        shots = _run_page(page, steps, ok, storage=storage)
        assert shots[0]["participant"] == "" and shots[0]["answers"] == {}, storage
        assert shots[0]["text"] == ""
        assert shots[-1]["text"].startswith("Thank you") and key not in shots[-1]["storage"]
    assert "graspstate-survey-draft:0123" in shots[-1]["storage"]  # another survey's: kept


def test_the_draft_key_is_one_per_survey(dataset, tmp_path):
    from graspstate.web.survey_app import draft_key

    db = tmp_path / "s.sqlite"
    key = _draft_key(_client(dataset, db).get("/").text)
    assert _draft_key(_client(dataset, db).get("/").text) == key  # a server restart
    assert _draft_key(_client(dataset, str(db)).get("/").text) == key
    other_db = _draft_key(_client(dataset, tmp_path / "t.sqlite").get("/").text)
    other_trials = _draft_key(_client(dataset, tmp_path / "u.sqlite", selection=["sandwich"])
                              .get("/").text)
    assert len({key, other_db, other_trials}) == 3
    trials = [("a", "1"), ("b", "2")]
    assert draft_key("sqlite:////x.sqlite", trials) == draft_key("sqlite:////x.sqlite",
                                                                  trials[::-1])
    secret = draft_key("postgresql://u:hunter2@db/s", trials)
    assert secret == draft_key("postgresql://u:other@db/s", trials)  # no password in it


@pytest.mark.postgres
def test_previous_version_keys_are_recomputed_on_postgresql(postgres_url):
    import uuid

    import sqlalchemy

    schema = f"survey_{uuid.uuid4().hex[:12]}"
    admin = sqlalchemy.create_engine(postgres_url.replace("postgresql://",
                                                          "postgresql+psycopg2://", 1))
    with admin.begin() as conn:
        conn.execute(sqlalchemy.text(f"CREATE SCHEMA {schema}"))
    url = f"{postgres_url}?options=-csearch_path%3D{schema}"
    try:
        engine = open_db(url)
        with engine.begin() as conn:  # as the previous graspstate keyed them
            conn.execute(sqlalchemy.text(
                "INSERT INTO participant (id, name, name_key, created_at) VALUES "
                "(1, 'Alice', 'alice', now()), (2, 'Ａｌｉｃｅ', 'ａｌｉｃｅ', now()), "
                "(3, 'ﬁona', 'ﬁona', now())"))
        engine.dispose()
        engine = open_db(url)
        with engine.connect() as conn:
            keys = dict(conn.execute(sqlalchemy.text(
                "SELECT name, name_key FROM participant")).all())
        assert keys == {"Alice": "alice", "Ａｌｉｃｅ": "alice", "ﬁona": "fiona"}
        assert "ix_participant_name_key" not in {
            i["name"] for i in sqlalchemy.inspect(engine).get_indexes("participant")}
        for name in ("ALICE", "Fiona"):
            with pytest.raises(AlreadySubmitted):
                record_submission(engine, name, {("cup", "t1"): 1}, {("cup", "t1")})
        with pytest.raises(InputError, match="too long once normalised"):
            record_submission(engine, "\ufdfa" * 40, {("cup", "t1"): 1}, {("cup", "t1")})
        engine.dispose()
    finally:
        with admin.begin() as conn:
            conn.execute(sqlalchemy.text(f"DROP SCHEMA {schema} CASCADE"))
        admin.dispose()


def test_a_survey_with_no_answers_yet_says_so_and_draws_no_chart(tmp_path, capsys):
    # it printed "trials rated appropriate by more than 90%: 0 of 0" and --png drew blank
    # axes from -0.045 to 0.045
    db = tmp_path / "s.sqlite"
    open_db(db).dispose()
    assert main(["survey", "report", "--db", str(db)]) == 0
    assert "survey: no answers yet (0 participants)" in capsys.readouterr().out
    assert main(["survey", "report", "--db", str(db), "--png", str(tmp_path / "s.png")]) == 2
    assert "--png=" in _error_line(capsys) and not (tmp_path / "s.png").exists()


def test_new_participant_after_a_saved_submission_enables_submit_again(server):
    # Submit stayed disabled after "New participant": the next person had to reload
    with urllib.request.urlopen(server + "/", timeout=5) as resp:
        page = resp.read().decode()
    shots = _run_page(page, [*_filled(dict.fromkeys(KEYS, 1)), "submit", "fresh"],
                      [{"status": 200, "payload": {"participant_id": 1, "answers": 4}}])
    assert shots[-2]["disabled"] is True and "New participant" in shots[-2]["text"]
    assert shots[-1]["disabled"] is False and shots[-1]["text"] == ""
