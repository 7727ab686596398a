"""Survey answers in SQL (SQLite file by default, any SQLAlchemy URL works).

One row per (participant, trial) answer; a participant's submission is stored in one
transaction, all answers or none, and a participant cannot answer the same trial twice.
"""

from __future__ import annotations

from collections import defaultdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import (
    DateTime,
    ForeignKey,
    Integer,
    String,
    UniqueConstraint,
    create_engine,
    func,
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from graspstate.errors import InputError
from graspstate.states import APPROPRIATE, STATE_NAMES

SURVEY_SCHEMA_VERSION = 1


class Base(DeclarativeBase):
    pass


class Participant(Base):
    __tablename__ = "participant"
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


def open_db(db: str | Path) -> Engine:
    engine = create_engine(db_url(db))
    Base.metadata.create_all(engine)
    return engine


def record_submission(engine: Engine, participant: str, answers: dict[tuple[str, str], int],
                      allowed: set[tuple[str, str]]) -> int:
    """Store one participant's answers atomically; returns the participant id."""
    if not participant.strip():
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
    with Session(engine) as session, session.begin():
        person = Participant(name=participant.strip(), created_at=datetime.now(UTC))
        session.add(person)
        session.flush()
        for (obj, tid), state in sorted(answers.items()):
            session.add(Rating(participant_id=person.id, object=obj, trial_id=tid,
                               state=int(state)))
        try:
            session.flush()
        except IntegrityError as exc:  # pragma: no cover - keys are unique per submission
            raise InputError("duplicate answer", field="answers") from exc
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
