"""Where grid results live: one row per task key in a SQLAlchemy table (SQLite by default; the dashboard's database
URL works too), so a rerun skips what is done and a report can be rebuilt from the rows alone."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import JSON, DateTime, Float, Integer, String, Text, create_engine, select
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column


class _Base(DeclarativeBase):
    pass


class TaskRow(_Base):
    __tablename__ = "experiment_tasks"
    key: Mapped[str] = mapped_column(String(40), primary_key=True)
    spec: Mapped[str] = mapped_column(String(200))
    task_id: Mapped[str] = mapped_column(String(300))
    kind: Mapped[str] = mapped_column(String(16))
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16))  # done | failed
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    seconds: Mapped[float] = mapped_column(Float, default=0.0)
    updated: Mapped[dt.datetime] = mapped_column(DateTime)


class ResultStore:
    def __init__(self, url: str):
        self.engine = create_engine(url)
        _Base.metadata.create_all(self.engine)

    def done(self, key: str) -> dict[str, Any] | None:
        with Session(self.engine) as session:
            row = session.get(TaskRow, key)
            return row.result if row is not None and row.status == "done" else None

    def record(self, key: str, *, spec: str, task_id: str, kind: str, params: dict[str, Any], status: str,
               attempts: int, result: dict[str, Any] | None = None, error: str | None = None) -> None:
        with Session(self.engine) as session:
            row = session.get(TaskRow, key) or TaskRow(key=key)
            row.spec, row.task_id, row.kind, row.params, row.status = spec, task_id, kind, params, status
            row.attempts, row.result, row.error = attempts, result, error
            row.seconds = float((result or {}).get("seconds", 0.0))
            row.updated = dt.datetime.now(dt.UTC).replace(tzinfo=None)
            session.merge(row)
            session.commit()

    def rows(self, spec: str) -> list[dict[str, Any]]:
        with Session(self.engine) as session:
            return [{"key": r.key, "task_id": r.task_id, "kind": r.kind, "status": r.status, "attempts": r.attempts,
                     "result": r.result, "error": r.error, "seconds": r.seconds}
                    for r in session.scalars(select(TaskRow).where(TaskRow.spec == spec)).all()]
