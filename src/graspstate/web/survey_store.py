"""Survey answers in SQL (SQLite file by default, any SQLAlchemy URL works).

One database is one survey: :func:`bind_trials` records the survey's trials (table
``survey_trial``) at the first ``survey serve`` and refuses another set later. One row per
(participant, trial) answer; a participant's
submission is stored in one transaction, all answers or none. A submission must answer every
trial of the survey, and a participant submits once: a second submission under the same name
with other answers raises :class:`AlreadySubmitted` (the web app answers 409). Sending the
stored answers again (the same trials, the same ratings: a page retrying after its reply was
lost) stores nothing and returns the stored submission's id with ``already_recorded`` set.
Names are compared by :func:`name_key` (Unicode NFKC normalisation, case folding, surrounding
whitespace stripped and inner runs of it made one space), so "Alice", " alice", "Ａｌｉｃｅ"
(full-width) and "ALICE" are one person, as are "ﬁona" and "fiona" or "Alice  Smith" and
"alice smith"; the name is stored as typed (stripped) next to its key ``participant.name_key``.

Databases written by an older graspstate open as they are: :func:`open_db` adds ``name_key``
where it is missing (no such column before schema 3; its API let a name submit more than once,
e.g. answering the trials in several goes or changing an answer) and recomputes every stored
key that differs from :func:`name_key` (schema 3 keys were only stripped and case folded), in
place, then keeps or adds the unique index ``ix_participant_name_key`` when the stored names
allow it (no two submissions share a key). Where they do not (e.g. "Alice" and "Ａｌｉｃｅ"
both submitted to an older graspstate), the old submissions are kept untouched, the database
has no such index, and the one-submission rule for new submissions is the check in
:func:`record_submission` alone.

Counting (:func:`survey_results`, ``survey report``): each participant (name key) counts once.
For every trial, a participant's answer is the one from their latest submission that answered
it (by ``created_at``, then row id); an earlier answer to the same trial is superseded and not
counted, and a trial answered only in an earlier submission still counts. Keys are computed
from the stored names when counting, so a report on a database of an older graspstate compares
names by the current rule too. A database without repeats counts exactly as before. The results
say what was found: ``submissions`` (rows), ``repeat_submissions`` (submissions beyond each
name's first), ``repeat_names`` (the names concerned), ``superseded_answers`` (answers replaced
by a later one and left out) and ``counting`` (this rule in one sentence). :func:`open_db` with
``create=False`` (reports) opens an existing survey database only, read-only: it neither
migrates nor indexes.

A ``postgresql://`` (or ``postgres://``) URL without a driver opens with psycopg2 (the
``postgres`` extra), as ``graspstate tune`` does, not SQLAlchemy 2.1's default psycopg 3. A
database that cannot be opened is an :class:`InputError` naming it, its password hidden.
"""

from __future__ import annotations

import contextlib
import unicodedata
from collections import defaultdict
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

from sqlalchemy import (
    DateTime,
    ForeignKey,
    Index,
    Integer,
    String,
    UniqueConstraint,
    bindparam,
    create_engine,
    func,
    inspect,
    or_,
    select,
    text,
    update,
)
from sqlalchemy.engine import URL, Connection, Engine, make_url
from sqlalchemy.exc import ArgumentError, DatabaseError, IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from graspstate.errors import InputError
from graspstate.states import APPROPRIATE, STATE_NAMES

# 2: one submission per name; 3: names compared by name_key; 4: name_key NFKC-normalised,
# inner whitespace collapsed (open_db recomputes schema 3 keys)
SURVEY_SCHEMA_VERSION = 4
NAME_MAX = 200
KEY_MAX = 3 * NAME_MAX  # the name_key column; a longer key (NFKC can expand) is refused
COUNTING_RULE = ("each participant counts once (names compared ignoring case, spacing and "
                 "Unicode compatibility forms such as full-width letters); per trial, their "
                 "latest answer counts and earlier answers to it are superseded")


class AlreadySubmitted(InputError):
    """This participant has already submitted other answers (the web app answers 409)."""


class Recorded(NamedTuple):
    """What :func:`record_submission` did: the participant's id, and whether exactly these
    answers were stored already under this name (a retry), so that nothing new was stored."""

    participant_id: int
    already_recorded: bool


class Base(DeclarativeBase):
    pass


class Participant(Base):
    __tablename__ = "participant"
    __table_args__ = (Index("ix_participant_name_key", "name_key", unique=True),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_MAX))
    # casefolding and NFKC can lengthen a name (ß -> ss, ﷺ -> 18 letters): record_submission
    # refuses keys longer than KEY_MAX (the column's length in every schema with it)
    name_key: Mapped[str | None] = mapped_column(String(KEY_MAX), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class Rating(Base):
    __tablename__ = "rating"
    __table_args__ = (UniqueConstraint("participant_id", "object", "trial_id"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"))
    object: Mapped[str] = mapped_column(String(128))
    trial_id: Mapped[str] = mapped_column(String(128))
    state: Mapped[int] = mapped_column(Integer)


class SurveyTrial(Base):
    """The trials this database's survey shows (written by the first ``survey serve``)."""

    __tablename__ = "survey_trial"
    object: Mapped[str] = mapped_column(String(128), primary_key=True)
    trial_id: Mapped[str] = mapped_column(String(128), primary_key=True)


def bind_trials(engine: Engine, trials: Sequence[tuple[str, str]], db: str | Path) -> None:
    """Make ``trials`` this database's survey, or refuse: one database is one survey.

    A new database (or one from an older graspstate, which did not record its trials) takes
    ``trials`` unless it holds answers to other trials; a database that recorded its trials
    must be served with exactly those, else the answers of two surveys would be counted
    together. :class:`InputError` naming the database otherwise.
    """
    wanted = set(trials)

    def refuse(why: str) -> None:
        raise InputError(f"{why}; one database is one survey: give a new --db for these "
                         f"{len(wanted)} trials", file=shown_db(db), field="--db")

    for attempt in range(2):  # a concurrent first serve may insert the same rows
        try:
            with Session(engine) as session, session.begin():
                bound = {(o, t) for o, t in session.execute(
                    select(SurveyTrial.object, SurveyTrial.trial_id)).all()}
                if bound:
                    if bound != wanted:
                        extra, missing = sorted(bound - wanted), sorted(wanted - bound)
                        shown = ", ".join(f"{o}/{t}" for o, t in (extra or missing)[:3])
                        refuse(f"this database's survey has {len(bound)} trials, "
                               f"{len(extra)} of them not among these and {len(missing)} "
                               f"of these not among them (e.g. {shown})")
                    return
                answered = {(o, t) for o, t in session.execute(
                    select(Rating.object, Rating.trial_id).distinct()).all()}
                if answered - wanted:
                    o, t = sorted(answered - wanted)[0]
                    refuse(f"it holds answers to {len(answered - wanted)} trial(s) not in "
                           f"this survey (e.g. {o}/{t})")
                session.add_all(SurveyTrial(object=o, trial_id=t) for o, t in sorted(wanted))
            return
        except IntegrityError:  # the other serve bound first: compare with its rows
            if attempt:
                raise


def survey_trial_keys(engine: Engine) -> set[tuple[str, str]]:
    """The trials :func:`bind_trials` recorded as this database's survey (empty if none)."""
    with Session(engine) as session:
        return {(o, t) for o, t in session.execute(
            select(SurveyTrial.object, SurveyTrial.trial_id)).all()}


def name_key(name: str | None) -> str:
    """Who a name is, for the one-submission rule and the report's counting: Unicode NFKC
    normalised and case folded (NFKC again after folding, so the key is normalised), with
    surrounding whitespace stripped and every inner run of it made one space. "Ａｌｉｃｅ"
    (full-width), " ALICE" and "alice" have one key, as do "ﬁona" and "fiona", "Straße" and
    "STRASSE", "Alice  Smith" and "alice smith"."""
    folded = unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", name or "").casefold())
    return " ".join(folded.split())


def db_url(db: str | Path) -> str:
    """A path becomes a SQLite URL; a URL is used as it is, except that PostgreSQL without a
    driver (``postgresql://``, libpq's ``postgres://``) gets psycopg2."""
    text = str(db)
    if "://" not in text:
        return f"sqlite:///{Path(text).resolve()}"
    for scheme in ("postgres://", "postgresql://"):
        if text.startswith(scheme):
            return "postgresql+psycopg2://" + text[len(scheme):]
    return text


def shown_db(db: str | Path) -> str:
    """``db`` for messages: a URL's password replaced by ``***``."""
    text = str(db)
    if "://" not in text:
        return text
    try:
        return make_url(text).render_as_string(hide_password=True)
    except (ArgumentError, ValueError):  # unparsable: the scheme only, never a password
        return text.split("://", 1)[0] + "://***"


def open_db(db: str | Path, *, create: bool = True) -> Engine:
    """The survey database; ``create=False`` requires an existing one (a SQLite file that
    exists, with the survey's tables) instead of creating an empty one, and changes nothing."""
    try:
        url = make_url(db_url(db))
    except (ArgumentError, ValueError):
        raise InputError("not a file path or an SQLAlchemy URL", file=shown_db(db),
                         field="--db") from None
    if not create and url.get_backend_name() == "sqlite":
        path = url.database
        if not path or path == ":memory:" or not Path(path).is_file():
            raise InputError("no such survey database", file=path or shown_db(db))
    engine = _engine(url, db)
    try:
        if not create:
            names = inspect(engine).get_table_names()
            # not survey_trial: databases of an older graspstate lack it and still report
            missing = [t for t in ("participant", "rating") if t not in names]
            if missing:
                raise InputError(f"not a survey database (no {missing[0]!r} table)",
                                 file=shown_db(db))
            return engine
        Base.metadata.create_all(engine)
        _upgrade(engine)
    except DatabaseError as exc:  # not a database, no such folder, refused login...
        engine.dispose()
        reason = str(exc.orig or exc).strip().splitlines()
        raise InputError("cannot open the survey database: "
                         + (reason[0] if reason else type(exc.orig).__name__),
                         file=shown_db(db)) from None
    except InputError:
        engine.dispose()
        raise
    return engine


def _engine(url: URL, db: str | Path) -> Engine:
    try:
        return create_engine(url)
    except ArgumentError as exc:  # an unknown dialect
        raise InputError(f"cannot open the survey database: {exc}", file=shown_db(db)) from None
    except ImportError as exc:  # its driver is not installed
        hint = (" (pip install 'graspstate[postgres]')"
                if url.get_backend_name() == "postgresql" else "")
        raise InputError(f"cannot open the survey database: no driver, {exc}{hint}",
                         file=shown_db(db)) from None


def _has_key_index(bind: Engine | Connection) -> bool:
    return "ix_participant_name_key" in {i["name"] for i in inspect(bind).get_indexes(
        "participant")}


def _upgrade(engine: Engine) -> None:
    """Bring a database from an older graspstate up to date in place: add ``name_key``, set
    every key that is missing or differs from :func:`name_key` (an older rule's), and keep or
    add its unique index unless stored repeat submissions share a key."""
    table = Participant.__table__
    (index,) = table.indexes
    if "name_key" not in {c["name"] for c in inspect(engine).get_columns("participant")}:
        column_type = table.c.name_key.type.compile(engine.dialect)
        with engine.begin() as conn:
            conn.execute(text(f"ALTER TABLE participant ADD COLUMN name_key {column_type}"))
    with engine.begin() as conn:
        rows = conn.execute(select(table.c.id, table.c.name, table.c.name_key)).all()
        wanted = [(pid, name_key(name), key) for pid, name, key in rows]
        stale = [{"b_id": pid, "b_key": new} for pid, new, key in wanted if key != new]
        if stale:
            # recomputed keys may coincide (two submissions that the older rule told apart),
            # even midway through the updates: without the index while they are rewritten,
            # and it is added back below when the keys allow it
            if _has_key_index(conn):
                index.drop(conn)
            conn.execute(update(table).where(table.c.id == bindparam("b_id"))
                         .values(name_key=bindparam("b_key")), stale)
    if _has_key_index(engine):
        return
    with Session(engine) as session:
        repeats = session.scalar(select(func.count()).select_from(
            select(Participant.name_key).group_by(Participant.name_key)
            .having(func.count() > 1).subquery()))
    if repeats:
        return  # old repeat submissions: record_submission's check keeps new ones out
    with contextlib.suppress(IntegrityError):  # a repeat stored since the count: as above
        index.create(engine, checkfirst=True)


def record_submission(engine: Engine, participant: str, answers: dict[tuple[str, str], int],
                      allowed: set[tuple[str, str]]) -> Recorded:
    """Store one participant's answers, one for every trial in ``allowed``, atomically.

    Raises :class:`AlreadySubmitted` when a submission under the same name (by
    :func:`name_key`) is stored already with other answers. When the one stored submission
    under that name holds exactly these answers (a retry whose first reply was lost), nothing
    is stored and its id is returned with ``already_recorded`` set."""
    name = participant.strip()
    if not name:
        raise InputError("must not be empty", field="participant", value=participant)
    if any(unicodedata.category(c) == "Cc" for c in name):  # PostgreSQL stores no NUL
        raise InputError("must not contain control characters", field="participant",
                         value=name[:40])
    if any(unicodedata.category(c) == "Cs" for c in name):  # JSON "\ud800": no UTF-8 for it
        raise InputError("must not contain lone surrogates", field="participant",
                         value=name[:40])
    if len(name) > NAME_MAX:
        raise InputError(f"must be at most {NAME_MAX} characters", field="participant",
                         value=name[:40] + "...")
    key = name_key(name)
    if not key:
        raise InputError("must not be only spaces", field="participant", value=name[:40])
    if len(key) > KEY_MAX:  # a VARCHAR(KEY_MAX) column: PostgreSQL would refuse it
        raise InputError(f"is too long once normalised (at most {KEY_MAX} characters, got "
                         f"{len(key)}); use a shorter name or code", field="participant",
                         value=name[:40] + "...")
    if not answers:
        raise InputError("no answers", field="answers")
    for trial, state in answers.items():
        if trial not in allowed:
            raise InputError("not a trial of this survey", field="trial",
                             value=f"{trial[0]}/{trial[1]}")
        if state not in (0, 1, 2):
            raise InputError("must be 0 (sliding), 1 (appropriate) or 2 (excessive)",
                             field=f"answers.{trial[0]}/{trial[1]}", value=state)
    missing = sorted(allowed - answers.keys())
    if missing:
        raise InputError(f"no answer for {len(missing)} of the {len(allowed)} trials: "
                         + ", ".join(f"{o}/{t}" for o, t in missing), field="answers")
    with contextlib.suppress(IntegrityError):  # the unique index: a concurrent submission
        return _store(engine, name, key, answers)  # under this name won; compare with it
    try:
        return _store(engine, name, key, answers)
    except IntegrityError as exc:
        raise AlreadySubmitted("has already submitted; each participant answers once",
                               field="participant", value=name) from exc


def _store(engine: Engine, name: str, key: str,
           answers: dict[tuple[str, str], int]) -> Recorded:
    """One transaction of :func:`record_submission` (IntegrityError when the unique index
    refuses the new row)."""
    with Session(engine) as session, session.begin():
        # rows without a key were written by an older graspstate after open_db filled them
        stored = session.execute(select(Participant.id, Participant.name, Participant.name_key)
                                 .where(or_(Participant.name_key == key,
                                            Participant.name_key.is_(None)))).all()
        earlier = [(pid, n) for pid, n, k in stored
                   if (k if k is not None else name_key(n)) == key]
        if earlier:
            if len(earlier) == 1:  # several: an older graspstate's repeats, never a retry
                pid = earlier[0][0]
                theirs = {(o, t): int(s) for o, t, s in session.execute(
                    select(Rating.object, Rating.trial_id, Rating.state)
                    .where(Rating.participant_id == pid)).all()}
                if theirs == {trial: int(state) for trial, state in answers.items()}:
                    return Recorded(int(pid), True)
            raise AlreadySubmitted(f"has already submitted (as {earlier[0][1]!r}), other "
                                   "answers than these; each participant answers once",
                                   field="participant", value=name)
        person = Participant(name=name, name_key=key, created_at=datetime.now(UTC))
        session.add(person)
        session.flush()  # IntegrityError here: a concurrent submission under this key
        for (obj, tid), state in sorted(answers.items()):
            session.add(Rating(participant_id=person.id, object=obj, trial_id=tid,
                               state=int(state)))
        return Recorded(int(person.id), False)


def _counted_answers(engine: Engine) -> tuple[dict[tuple[Any, str, str], tuple[int, int]],
                                                list[Any], dict[str, list[str]], int]:
    """The answers the report counts: per (participant key, object, trial), the latest
    submission's (rank, state); with the submissions oldest first, each key's spellings in
    that order, and the number of stored ratings."""
    with Session(engine) as session:
        people = session.execute(select(Participant.id, Participant.name,
                                        Participant.created_at)).all()
        ratings = session.execute(select(Rating.participant_id, Rating.object,
                                         Rating.trial_id, Rating.state)).all()
    # oldest submission first: by created_at (missing ones first), then row id
    people = sorted(people, key=lambda p: (p.created_at is not None,
                                           p.created_at or datetime.min, p.id))
    rank = {p.id: i for i, p in enumerate(people)}
    person = {p.id: name_key(p.name) for p in people}
    submissions: dict[str, list[str]] = defaultdict(list)
    for p in people:
        submissions[person[p.id]].append(p.name)
    latest: dict[tuple[Any, str, str], tuple[int, int]] = {}
    for pid, obj, tid, state in ratings:
        who = person.get(pid, ("unknown participant id", pid))  # orphans count on their own
        cell = (who, obj, tid)
        order = rank.get(pid, -1)
        if cell not in latest or order > latest[cell][0]:
            latest[cell] = (order, int(state))
    return latest, people, submissions, len(ratings)


def survey_ratings(engine: Engine) -> list[dict[str, Any]]:
    """Every answer the report counts, one row each (for inter-rater agreement and other
    analyses): ``participant`` (the name as last entered), ``object``, ``trial_id``,
    ``state`` (0/1/2), ``state_name`` and ``submitted_at`` (ISO 8601, or None when an old
    database did not record it), sorted by participant, object and trial."""
    latest, people, submissions, _ = _counted_answers(engine)
    when = [p.created_at for p in people]
    rows = []
    for (who, obj, tid), (order, state) in latest.items():
        name = submissions[who][-1] if isinstance(who, str) else f"participant id {who[1]}"
        at = when[order] if order >= 0 else None
        if at is not None and at.tzinfo is None:  # SQLite drops the offset; written in UTC
            at = at.replace(tzinfo=UTC)
        rows.append({"participant": name, "object": obj, "trial_id": tid, "state": state,
                     "state_name": STATE_NAMES[state],
                     "submitted_at": at.isoformat() if at is not None else None})
    return sorted(rows, key=lambda r: (r["participant"], r["object"], r["trial_id"]))


def survey_results(engine: Engine) -> dict[str, Any]:
    """Counts per trial and the share rating it appropriate (the paper's Fig. 8), each
    participant counted once with their latest answer per trial (see the module doc)."""
    latest, people, submissions, n_ratings = _counted_answers(engine)
    counts: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0, 0])
    for (_, obj, tid), (_, state) in latest.items():
        counts[(obj, tid)][state] += 1
    trials = []
    for (obj, tid), c in sorted(counts.items()):
        total = sum(c)
        trials.append({"object": obj, "trial_id": tid,
                       "counts": dict(zip(STATE_NAMES, c, strict=True)), "responses": total,
                       "appropriate_share": c[APPROPRIATE] / total if total else None})
    return {"participants": len(submissions), "trials": trials,
            "trials_over_90pct_appropriate": sum(
                1 for t in trials if t["appropriate_share"] is not None
                and t["appropriate_share"] > 0.9),
            "submissions": len(people),
            "repeat_submissions": len(people) - len(submissions),
            "repeat_names": sorted(names[-1] for names in submissions.values()
                                   if len(names) > 1),
            "superseded_answers": n_ratings - len(latest),
            "counting": COUNTING_RULE}
