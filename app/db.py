"""Persistence: the dashboard's tables (SQLAlchemy; SQLite by default, any SQLAlchemy URL works).

Trajectories are stored as the states of the game as played (compressed JSON), so a replay is exact and needs no
policy or seed.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
    create_engine,
    event,
    inspect,
    text,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, sessionmaker


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC).replace(tzinfo=None)


class CorruptRow(Exception):
    """A stored row that cannot be read (its JSON does not parse): answered 409 naming it, never a crash."""


class StoredJSON(TypeDecorator):
    """SQLAlchemy's JSON column (the same storage), whose unreadable values raise ``CorruptRow`` with the reason
    instead of a bare decoding error deep inside a query."""

    impl = JSON
    cache_ok = True

    def result_processor(self, dialect, coltype):
        inner = super().result_processor(dialect, coltype)
        if inner is None:
            return None

        def process(value):
            try:
                return inner(value)
            except ValueError as error:  # json.JSONDecodeError, and bad UTF-8
                raise CorruptRow(f"a stored row is corrupted: a JSON field does not parse ({error}); it cannot "
                                 "be read") from error

        return process


class Base(DeclarativeBase):
    pass


class ScenarioRow(Base):
    """A layout and the unit perturbations of its start state (validated when stored)."""

    __tablename__ = "scenarios"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    layout: Mapped[str] = mapped_column(String(64))
    units: Mapped[list[dict[str, Any]]] = mapped_column(StoredJSON)
    source: Mapped[str] = mapped_column(String(32), default="user")  # user | attack | import
    comparison: Mapped[dict[str, int] | None] = mapped_column(StoredJSON, nullable=True)
    """The evaluations (clean, yours, attack: evaluation ids) of the comparison saved with the scenario."""
    created: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class TrajectoryRow(Base):
    """One game as played: ``frames`` is zlib-compressed JSON of its states, ``rewards`` the team reward per step.
    With a ``partner`` the agent played chef 0 and the partner chef 1 (cross-play game 0, core.eval)."""

    __tablename__ = "trajectories"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    agent: Mapped[str] = mapped_column(String(200))
    partner: Mapped[str | None] = mapped_column(String(200), nullable=True)
    layout: Mapped[str] = mapped_column(String(64))
    units: Mapped[list[dict[str, Any]]] = mapped_column(StoredJSON)
    seed: Mapped[int] = mapped_column(Integer)
    steps: Mapped[int] = mapped_column(Integer)
    rewards: Mapped[list[int]] = mapped_column(StoredJSON)
    frames: Mapped[bytes] = mapped_column(LargeBinary)
    actions: Mapped[list[list[int]] | None] = mapped_column(StoredJSON, nullable=True)
    """The joint action of every step (null in games stored before actions were kept)."""
    created: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class EvaluationRow(Base):
    """An agent evaluated on a scenario (or on the clean start when ``scenario_id`` is null), in self-play, or in
    cross-play with ``partner`` (null: self-play)."""

    __tablename__ = "evaluations"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    agent: Mapped[str] = mapped_column(String(200))
    partner: Mapped[str | None] = mapped_column(String(200), nullable=True)
    layout: Mapped[str] = mapped_column(String(64))
    scenario_id: Mapped[int | None] = mapped_column(ForeignKey("scenarios.id", ondelete="SET NULL"), nullable=True)
    units: Mapped[list[dict[str, Any]]] = mapped_column(StoredJSON)
    games: Mapped[int] = mapped_column(Integer)
    steps: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(Integer)
    greedy: Mapped[int] = mapped_column(Integer, default=0)
    mean: Mapped[float] = mapped_column(Float)
    se: Mapped[float] = mapped_column(Float)
    seconds: Mapped[float] = mapped_column(Float)
    trajectory_id: Mapped[int | None] = mapped_column(ForeignKey("trajectories.id"), nullable=True)
    created: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class AttackRow(Base):
    """A cached attack result (every unit's J and the top-k states) keyed by agent and settings."""

    __tablename__ = "attacks"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    key: Mapped[str] = mapped_column(String(400), unique=True)
    agent: Mapped[str] = mapped_column(String(200))
    document: Mapped[dict[str, Any]] = mapped_column(StoredJSON)
    created: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class TrueDropRow(Base):
    """Cached true drops (every unit's score drop from one start, core.attack.ground_truth) keyed by agent file,
    start and protocol."""

    __tablename__ = "true_drops"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    key: Mapped[str] = mapped_column(String(400), unique=True)
    agent: Mapped[str] = mapped_column(String(200))
    document: Mapped[dict[str, Any]] = mapped_column(StoredJSON)
    created: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class JobRow(Base):
    """A background job (a defense run). ``status``: queued, running, cancelling, cancelled, interrupted, failed, done."""

    __tablename__ = "jobs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(32))
    spec: Mapped[dict[str, Any]] = mapped_column(StoredJSON)
    status: Mapped[str] = mapped_column(String(16), default="queued")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    stage: Mapped[str] = mapped_column(String(32), default="")
    metrics: Mapped[list[dict[str, Any]]] = mapped_column(StoredJSON, default=list)
    log: Mapped[str] = mapped_column(Text, default="")
    result_agent: Mapped[str | None] = mapped_column(String(200), nullable=True)
    result: Mapped[dict[str, Any] | None] = mapped_column(StoredJSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    pid: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    started: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    finished: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)


def make_engine(url: str) -> Engine:
    """An engine with the tables created. SQLite gets WAL and a busy timeout: the web threads and the job workers
    write concurrently."""
    kwargs: dict[str, Any] = {}
    if url.startswith("sqlite"):
        kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
    engine = create_engine(url, **kwargs)
    if url.startswith("sqlite"):
        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(connection, _record) -> None:
            cursor = connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()
    Base.metadata.create_all(engine)
    add_missing_columns(engine)
    return engine


def add_missing_columns(engine: Engine) -> list[str]:
    """Bring a database made by an older batlab up to these tables: ``create_all`` makes missing tables but never
    alters existing ones, so every column added since (all nullable, so old rows stay valid and read as null) is
    added with ``ALTER TABLE ... ADD COLUMN``. Returns the ``table.column`` names it added."""
    added = []
    existing = inspect(engine)
    for table in Base.metadata.sorted_tables:
        present = {column["name"] for column in existing.get_columns(table.name)}
        for column in table.columns:
            if column.name in present:
                continue
            if not column.nullable:
                raise RuntimeError(f"the database's table {table.name!r} lacks the column {column.name!r}, which "
                                   "cannot be added to existing rows (it is not nullable); start a new database")
            kind = column.type.compile(dialect=engine.dialect)
            with engine.begin() as connection:
                connection.execute(text(f'ALTER TABLE "{table.name}" ADD COLUMN "{column.name}" {kind}'))
            added.append(f"{table.name}.{column.name}")
    return added


def make_sessionmaker(engine: Engine) -> sessionmaker:
    return sessionmaker(engine, expire_on_commit=False)
