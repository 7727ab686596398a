"""Survey answers in SQL (SQLite file by default, any SQLAlchemy URL works).

One database is one survey. One row per (participant, trial) answer; a participant's
submission is stored in one transaction, all answers or none. A submission must answer every
trial of the survey, and a participant name (whitespace stripped) submits once: a repeat
raises :class:`AlreadySubmitted` (the unique index ``ix_participant_name``, added in place to
a database written before it existed). :func:`open_db` with ``create=False`` (reports) opens
an existing survey database only.
"""

from __future__ import annotations

from collections import defaultdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import (
    DateTime,
    ForeignKey,
    Index,
    Integer,
    String,
    UniqueConstraint,
    create_engine,
    func,
    inspect,
    select,
)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from graspstate.errors import InputError
from graspstate.states import APPROPRIATE, STATE_NAMES

SURVEY_SCHEMA_VERSION = 2  # 2: participant names are unique


class AlreadySubmitted(InputError):
    """This participant has already submitted (the web app answers 409)."""


class Base(DeclarativeBase):
    pass


class Participant(Base):
    __tablename__ = "participant"
    __table_args__ = (Index("ix_participant_name", "name", unique=True),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class Rating(Base):
    __tablename__ = "rating"
    __table_args__ = (UniqueConstraint("participant_id", "object", "trial_id"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id"))
    object: Mapped[str] = mapped_column(String(128))
    trial_id: Mapped[str] = mapped_column(String(128))
    state: Mapped[int] = mapped_column(Integer)


def db_url(db: str | Path) -> str:
    """A path becomes a SQLite URL; a URL is used as it is."""
    text = str(db)
    return text if "://" in text else f"sqlite:///{Path(text).resolve()}"


def open_db(db: str | Path, *, create: bool = True) -> Engine:
    """The survey database; ``create=False`` requires an existing one (a SQLite file that
    exists, with the survey's tables) instead of creating an empty one."""
    url = make_url(db_url(db))
    if not create and url.get_backend_name() == "sqlite":
        path = url.database
        if not path or path == ":memory:" or not Path(path).is_file():
            raise InputError("no such survey database", file=path or str(db))
    engine = create_engine(url)
    if not create:
        names = inspect(engine).get_table_names()
        missing = [t for t in Base.metadata.tables if t not in names]
        if missing:
            engine.dispose()
            raise InputError(f"not a survey database (no {missing[0]!r} table)", file=db)
        return engine
    Base.metadata.create_all(engine)
    _add_unique_names(engine, db)
    return engine


def _add_unique_names(engine: Engine, db: str | Path) -> None:
    """Add ``ix_participant_name`` to a database written before it existed."""
    (index,) = Participant.__table__.indexes
    try:
        index.create(engine, checkfirst=True)
    except IntegrityError:
        with Session(engine) as session:
            names = session.scalars(select(Participant.name).group_by(Participant.name)
                                    .having(func.count() > 1).order_by(Participant.name)).all()
        engine.dispose()
        raise InputError("participant names repeat (repeat submissions stored by an older "
                         "graspstate); keep one submission per name: "
                         + ", ".join(names), file=db, field="participant.name") from None


def record_submission(engine: Engine, participant: str, answers: dict[tuple[str, str], int],
                      allowed: set[tuple[str, str]]) -> int:
    """Store one participant's answers, one for every trial in ``allowed``, atomically;
    returns the participant id. Raises :class:`AlreadySubmitted` on a repeat submission."""
    name = participant.strip()
    if not name:
        raise InputError("must not be empty", field="participant", value=participant)
    if not answers:
        raise InputError("no answers", field="answers")
    for key, state in answers.items():
        if key not in allowed:
            raise InputError("not a trial of this survey", field="trial",
                             value=f"{key[0]}/{key[1]}")
        if state not in (0, 1, 2):
            raise InputError("must be 0 (sliding), 1 (appropriate) or 2 (excessive)",
                             field=f"answers.{key[0]}/{key[1]}", value=state)
    missing = sorted(allowed - answers.keys())
    if missing:
        raise InputError(f"no answer for {len(missing)} of the {len(allowed)} trials: "
                         + ", ".join(f"{o}/{t}" for o, t in missing), field="answers")
    with Session(engine) as session, session.begin():
        person = Participant(name=name, created_at=datetime.now(UTC))
        session.add(person)
        try:
            session.flush()
        except IntegrityError as exc:
            raise AlreadySubmitted("has already submitted; each participant answers once",
                                   field="participant", value=name) from exc
        for (obj, tid), state in sorted(answers.items()):
            session.add(Rating(participant_id=person.id, object=obj, trial_id=tid,
                               state=int(state)))
        return int(person.id)


def survey_results(engine: Engine) -> dict[str, Any]:
    """Counts per trial and the share rating it appropriate (the paper's Fig. 8)."""
    with Session(engine) as session:
        rows = session.execute(select(Rating.object, Rating.trial_id, Rating.state,
                                      func.count()).group_by(
            Rating.object, Rating.trial_id, Rating.state)).all()
        n_participants = session.scalar(select(func.count()).select_from(Participant)) or 0
    counts: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0, 0])
    for obj, tid, state, n in rows:
        counts[(obj, tid)][state] += int(n)
    trials = []
    for (obj, tid), c in sorted(counts.items()):
        total = sum(c)
        trials.append({"object": obj, "trial_id": tid,
                       "counts": dict(zip(STATE_NAMES, c, strict=True)), "responses": total,
                       "appropriate_share": c[APPROPRIATE] / total if total else None})
    return {"participants": int(n_participants), "trials": trials,
            "trials_over_90pct_appropriate": sum(
                1 for t in trials if t["appropriate_share"] is not None
                and t["appropriate_share"] > 0.9)}
