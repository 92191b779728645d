"""Projects: create, list (the caller's only), read, rename, delete."""

from __future__ import annotations

from fastapi import APIRouter, Response
from sqlalchemy import func, select

from backend import crud
from backend.api.deps import ApiError, CurrentUser, PageDep, PathId, SessionDep, errors, owned_project
from backend.jobs.states import UNFINISHED
from backend.models import Job, Project
from backend.schemas import ProjectCreate, ProjectOut, ProjectUpdate

router = APIRouter(prefix="/projects", tags=["projects"])


@router.post("", operation_id="create_project", response_model=ProjectOut, status_code=201)
def create_project(body: ProjectCreate, user: CurrentUser, session: SessionDep) -> Project:
    project = Project(name=body.name, owner_id=user.id)
    session.add(project)
    session.commit()
    return project


@router.get("", operation_id="list_projects", response_model=list[ProjectOut])
async def list_projects(
    user: CurrentUser, session: SessionDep, page: PageDep, response: Response
) -> list[Project]:
    query = select(Project).where(Project.owner_id == user.id).order_by(Project.id)
    return crud.paged(session, query, page.limit, page.offset, response)


@router.get("/{project_id}", operation_id="read_project", response_model=ProjectOut)
async def read_project(project_id: PathId, user: CurrentUser, session: SessionDep) -> Project:
    return owned_project(session, user, project_id)


@router.patch("/{project_id}", operation_id="update_project", response_model=ProjectOut)
def update_project(
    project_id: PathId, body: ProjectUpdate, user: CurrentUser, session: SessionDep
) -> Project:
    project = owned_project(session, user, project_id)
    project.name = body.name
    session.commit()
    return project


@router.delete(
    "/{project_id}",
    operation_id="delete_project",
    status_code=204,
    responses=errors((409, "conflict: a job of the project has not ended")),
)
def delete_project(project_id: PathId, user: CurrentUser, session: SessionDep) -> Response:
    project = owned_project(session, user, project_id)
    active = session.scalar(
        select(func.count()).where(Job.project_id == project.id, Job.state.in_(UNFINISHED))
    )
    if active:
        raise ApiError(
            409, "conflict", f"project {project_id} has {active} unfinished job(s); cancel them first"
        )
    session.delete(project)
    session.commit()
    return Response(status_code=204)
