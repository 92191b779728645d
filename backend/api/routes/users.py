"""Users and API tokens: who am I, create a user (admins), make, list and revoke my own tokens, and
revoke every token of a user (admins: how a user is disabled)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from sqlalchemy import select

from backend import crud
from backend.api.deps import (
    AdminUser,
    ApiError,
    CurrentUser,
    PathId,
    SessionDep,
    SettingsDep,
    errors,
    token_expiry,
)
from backend.models import ApiToken, User
from backend.schemas import RevokedCount, TokenInfo, TokenOut, UserCreate, UserOut, UserWithToken

router = APIRouter(prefix="/users", tags=["users"])


@router.get("/me", operation_id="read_current_user", response_model=UserOut)
async def read_current_user(user: CurrentUser) -> UserOut:
    return UserOut.model_validate(user)


@router.post(
    "",
    operation_id="create_user",
    response_model=UserWithToken,
    status_code=201,
    responses=errors((403, "forbidden: not an admin"), (409, "conflict: the name is taken")),
)
def create_user(
    body: UserCreate, _admin: AdminUser, session: SessionDep, settings: SettingsDep
) -> UserWithToken:
    try:
        user, token = crud.create_user(session, settings, body.name, body.is_admin)
    except crud.NameTaken as error:
        raise ApiError(409, "conflict", str(error)) from error
    return UserWithToken(**UserOut.model_validate(user).model_dump(), token=token)


@router.post("/me/tokens", operation_id="create_token", response_model=TokenOut, status_code=201)
def create_token(user: CurrentUser, session: SessionDep, settings: SettingsDep) -> TokenOut:
    row, token = crud.create_token(session, settings, user)
    session.commit()
    return TokenOut(id=row.id, token=token)


@router.get("/me/tokens", operation_id="list_tokens", response_model=list[TokenInfo])
def list_tokens(user: CurrentUser, session: SessionDep, settings: SettingsDep) -> list[TokenInfo]:
    rows = session.scalars(select(ApiToken).where(ApiToken.user_id == user.id).order_by(ApiToken.id))
    return [
        TokenInfo(
            id=row.id,
            created_at=row.created_at,
            expires_at=token_expiry(row.created_at, settings),
            revoked=row.revoked,
        )
        for row in rows
    ]


@router.delete("/me/tokens/{token_id}", operation_id="revoke_token", status_code=204)
def revoke_token(token_id: PathId, user: CurrentUser, session: SessionDep) -> Response:
    owned = session.scalar(select(ApiToken.id).where(ApiToken.id == token_id, ApiToken.user_id == user.id))
    if owned is None:
        raise ApiError(404, "not_found", f"token {token_id} not found")
    crud.revoke_tokens(session, user.id, token_id)
    return Response(status_code=204)


@router.post(
    "/{user_id}/revoke-tokens",
    operation_id="revoke_user_tokens",
    response_model=RevokedCount,
    responses=errors((403, "forbidden: not an admin")),
)
def revoke_user_tokens(user_id: PathId, _admin: AdminUser, session: SessionDep) -> RevokedCount:
    if session.get(User, user_id) is None:
        raise ApiError(404, "not_found", f"user {user_id} not found")
    return RevokedCount(revoked=crud.revoke_tokens(session, user_id))
