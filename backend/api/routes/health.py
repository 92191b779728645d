"""`GET /api/health`: the one unauthenticated endpoint (load balancers and scripts poll it)."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text

from backend.api.deps import ApiError, SessionDep
from backend.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", operation_id="health", response_model=Health)
async def health(session: SessionDep) -> Health:
    try:
        session.execute(text("SELECT 1"))
    except Exception as error:
        raise ApiError(
            503, "database_unavailable", f"database does not answer: {type(error).__name__}"
        ) from error
    return Health(status="ok", database="ok", version="0.1.0")
