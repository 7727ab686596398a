"""Where a study lives: a journal file (one machine, many processes) or PostgreSQL (many).

``--storage`` is either a file path, opened as Optuna's :class:`JournalStorage` on a
journal file (append-only log, safe for several processes of one machine; Optuna advises
against SQLite for parallel workers; see :class:`FlushedJournalFileBackend`), or a
``postgresql://`` URL, opened as :class:`RDBStorage` with heartbeats so a trial of a killed
worker is failed after a grace period instead of blocking the study forever. Anything else
with ``://`` in it (``sqlite://``, ``mysql://``, ...) is refused, never taken for a path;
:func:`check_storage` does that before anything is created, and :func:`describe` is how a
spec is shown (any password as ``***``).

Workers agree on the trial count through a *claim lock* held while counting the study's
trials and asking for the next one: an ``fcntl`` lock on ``<journal>.claim.lock`` for a
journal, a session advisory lock (``pg_advisory_lock``) for PostgreSQL. So W workers on one
study stop at exactly N trials, never N + W - 1.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import threading
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage, RDBStorage
from optuna.storages.journal import JournalFileBackend, JournalStorage

from graspstate.data.atomic import file_lock
from graspstate.errors import InputError

POSTGRES_SCHEMES = ("postgresql://", "postgresql+psycopg2://", "postgres://")
HEARTBEAT_INTERVAL_S = 20
HEARTBEAT_GRACE_S = 120
SQLITE_MAGIC = b"SQLite format 3\x00"
URL_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*)://")
_QUERY_SECRET = re.compile(r"(?i)([?&;](?:password|passwd|pwd|pass)=)[^&;#]*")


class FlushedJournalFileBackend(JournalFileBackend):
    """Optuna's journal file, each append flushed to the OS but not ``fsync``-ed.

    Same file format, same lock (a symlink lock next to the file, valid on NFS too), same
    reader; other processes see every append at once, since they read through the OS page
    cache. What changes is durability against a power cut or kernel crash: Optuna's backend
    fsyncs every operation (3.6 ms each on this project's VM disk, and a trial is about 12
    operations), which made the storage slower than the trial itself. :meth:`sync` fsyncs the
    file; every worker calls it when it stops.
    """

    def append_logs(self, logs: list[dict[str, Any]]) -> None:
        text = "\n".join(json.dumps(log, separators=(",", ":")) for log in logs) + "\n"
        self._lock.acquire()
        try:
            with open(self._file_path, "ab") as fh:
                fh.write(text.encode("utf-8"))
        finally:
            self._lock.release()

    def sync(self) -> None:
        with open(self._file_path, "ab") as fh:
            os.fsync(fh.fileno())


def is_postgres_url(spec: str) -> bool:
    return spec.startswith(POSTGRES_SCHEMES)


def is_url(spec: str) -> bool:
    """``spec`` looks like a URL (``scheme://...``, or ``://`` anywhere), not a file path."""
    return "://" in spec


def describe(spec: str) -> str:
    """The storage spec with any password replaced by ``***`` (for logs, errors and JSON).

    For every URL, not only the supported ones: ``user:pass@`` becomes ``user:***@`` (up to
    the last ``@``, so a password with an unescaped ``@`` is hidden whole) and a
    ``password=`` query value becomes ``password=***``."""
    if not is_url(spec):
        return spec
    scheme, _, rest = spec.partition("://")
    at = rest.rfind("@")
    if at >= 0:
        colon = rest.find(":")
        if 0 <= colon < at:
            rest = rest[:colon + 1] + "***" + rest[at:]
    return scheme + "://" + _QUERY_SECRET.sub(r"\1***", rest)


def check_storage(spec: str | Path) -> str:
    """The ``--storage`` spec to open, checked without creating anything: a supported URL as
    given, or a journal file path made absolute (workers may run in another folder).

    InputError (naming ``--storage``, password hidden) for an empty spec, a URL of another
    scheme (``sqlite://``, ``mysql://``, ...), a folder, or an existing file that is not a
    journal."""
    spec = str(spec)
    if not spec:
        raise InputError("empty storage", field="--storage", value=spec)
    if is_postgres_url(spec):
        if spec.split("?", 1)[0].count("@") > 1:  # libpq would take part of it for the host
            raise InputError("more than one '@' in the URL: write an '@' of the user name or "
                             "password as %40", field="--storage", value=describe(spec))
        return spec
    if is_url(spec):
        match = URL_SCHEME.match(spec)
        scheme = match.group(1) if match else ""
        why = (" (Optuna advises against SQLite for parallel workers)"
               if scheme.lower().startswith("sqlite") else "")
        raise InputError(f"unsupported {scheme + '://' if scheme else ''} URL: storage must "
                         f"be a journal file path or a postgresql:// URL{why}",
                         field="--storage", value=describe(spec))
    path = Path(spec)
    if path.is_dir():
        raise InputError("storage is a folder; give a journal file path inside it",
                         field="--storage", value=spec)
    _check_journal_file(path)
    return str(path.resolve())


def _sqlalchemy_url(spec: str) -> str:
    """The URL SQLAlchemy should open: ``postgres://`` (libpq's alias, which SQLAlchemy 2
    rejects) becomes ``postgresql://``, and a URL without a driver gets psycopg2 (the
    ``postgres`` extra), since SQLAlchemy 2.1 defaults to psycopg 3 instead."""
    if spec.startswith("postgres://"):
        spec = "postgresql://" + spec[len("postgres://"):]
    if spec.startswith("postgresql://"):
        spec = "postgresql+psycopg2://" + spec[len("postgresql://"):]
    return spec


@dataclass
class StudyStorage:
    """An opened storage and the claim lock of its workers."""

    spec: str
    storage: BaseStorage
    _engine: Any = field(default=None, repr=False)
    _journal: FlushedJournalFileBackend | None = field(default=None, repr=False)

    @property
    def is_postgres(self) -> bool:
        return is_postgres_url(self.spec)

    @contextlib.contextmanager
    def claim_lock(self, study_name: str) -> Iterator[None]:
        """Exclusive among every worker of ``study_name`` on this storage, on any machine."""
        if not self.is_postgres:
            with file_lock(Path(self.spec).with_name(Path(self.spec).name + ".claim.lock")):
                yield
            return
        from sqlalchemy import text

        key = _advisory_key(study_name)
        with self._engine.connect() as conn:
            conn.execute(text("SELECT pg_advisory_lock(:k)"), {"k": key})
            try:
                yield
            finally:
                conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": key})
                conn.commit()

    @contextlib.contextmanager
    def heartbeat(self, trial: optuna.trial.Trial) -> Iterator[None]:
        """Record the trial's heartbeat every few seconds while it runs (PostgreSQL only)."""
        if not isinstance(self.storage, RDBStorage):
            yield
            return
        stop = threading.Event()
        trial_id = trial._trial_id
        self.storage.record_heartbeat(trial_id)

        def beat() -> None:
            while not stop.wait(HEARTBEAT_INTERVAL_S):
                self.storage.record_heartbeat(trial_id)

        thread = threading.Thread(target=beat, name="graspstate-heartbeat", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    def close(self) -> None:
        if self._journal is not None:
            self._journal.sync()
        if self._engine is not None:
            self._engine.dispose()
            self._engine = None
        if isinstance(self.storage, RDBStorage):
            self.storage.remove_session()
            self.storage.engine.dispose()


def _advisory_key(study_name: str) -> int:
    """A stable signed 64-bit key for ``pg_advisory_lock`` from the study name."""
    digest = hashlib.blake2b(f"graspstate-tune:{study_name}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big", signed=True)


def open_storage(spec: str | Path) -> StudyStorage:
    """Open ``spec``: a ``postgresql://`` URL, or a journal file path (created if missing);
    anything else is refused as :func:`check_storage` refuses it."""
    spec = str(spec)
    checked = check_storage(spec)
    if is_postgres_url(checked):
        return _open_postgres(checked)
    path = Path(spec)
    path.parent.mkdir(parents=True, exist_ok=True)
    backend = FlushedJournalFileBackend(str(path))
    return StudyStorage(spec=str(path), storage=JournalStorage(backend), _journal=backend)


def _check_journal_file(path: Path) -> None:
    """Refuse an existing file that is not an Optuna journal (an SQLite database from an
    earlier Optuna run, say), which Optuna's reader would fail on with a bare decoding error.
    Judged by the first line only, and only once it is complete."""
    try:
        with open(path, "rb") as fh:
            head = fh.readline(1 << 20)
    except FileNotFoundError:
        return
    if head.startswith(SQLITE_MAGIC):
        raise InputError("is an SQLite database; tune stores a study in an Optuna journal "
                         "file or PostgreSQL (Optuna advises against SQLite for parallel "
                         "workers): give a new journal file path", field="--storage",
                         value=str(path))
    if not head.endswith(b"\n"):
        return  # empty, or its first record still being written
    try:
        first = json.loads(head)
    except ValueError:  # also UnicodeDecodeError
        first = None
    if not isinstance(first, dict) or "op_code" not in first:
        raise InputError("exists and is not an Optuna journal file (give a new path or a "
                         "journal written by graspstate tune)", field="--storage",
                         value=str(path))


def _open_postgres(spec: str) -> StudyStorage:
    try:
        import psycopg2  # noqa: F401
    except ImportError:
        raise InputError("PostgreSQL storage needs psycopg2: pip install 'graspstate[postgres]'",
                         field="--storage", value=describe(spec)) from None
    import sqlalchemy
    from sqlalchemy.exc import OperationalError

    url = _sqlalchemy_url(spec)
    try:
        with warnings.catch_warnings():  # heartbeats are "experimental" since Optuna 2.9
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            storage = RDBStorage(url, heartbeat_interval=HEARTBEAT_INTERVAL_S,
                                 grace_period=HEARTBEAT_GRACE_S,
                                 engine_kwargs={"pool_pre_ping": True})
    except (OperationalError, sqlalchemy.exc.ArgumentError) as exc:
        reason = str(getattr(exc, "orig", exc) or exc).strip().splitlines()[0]
        password = _url_password(url)
        if password:
            reason = reason.replace(password, "***")
        raise InputError(f"cannot open PostgreSQL storage: {reason}", field="--storage",
                         value=describe(spec)) from None
    engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool)
    return StudyStorage(spec=spec, storage=storage, _engine=engine)


def _url_password(url: str) -> str | None:
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).password
    except Exception:
        return None
