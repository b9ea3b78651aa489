"""Dependencies shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Query, Request

from app.service import AppService


def get_service(request: Request) -> AppService:
    return request.app.state.service


ServiceDep = Annotated[AppService, Depends(get_service)]

# Row ids: positive and within SQLite's 64-bit integers (a larger number would overflow the query, not miss).
MAX_ID = 2**62
RowId = Annotated[int, Path(ge=1, le=MAX_ID)]
OptionalRowId = Annotated[int | None, Query(ge=1, le=MAX_ID)]
