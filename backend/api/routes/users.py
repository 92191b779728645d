"""Users and API tokens: who am I, create a user (admins), create another token for myself."""

from __future__ import annotations

from fastapi import APIRouter

from backend import crud
from backend.api.deps import AdminUser, ApiError, CurrentUser, SessionDep, SettingsDep
from backend.schemas import TokenOut, UserCreate, UserOut, UserWithToken

router = APIRouter(prefix="/users", tags=["users"])


@router.get("/me", operation_id="read_current_user", response_model=UserOut)
async def read_current_user(user: CurrentUser) -> UserOut:
    return UserOut.model_validate(user)


@router.post("", operation_id="create_user", response_model=UserWithToken, status_code=201)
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
