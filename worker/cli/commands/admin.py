"""`facecloning admin ...`: bootstrap and maintain a service deployment from the shell.

`create-user NAME [--admin]` creates a user and prints its API token on the last line (the way to get
the first token of a fresh installation); `revoke-tokens NAME` revokes every token of a user (how a
user is disabled); `migrate` upgrades the database; `gc` removes blobs that no row references. All
read the same `Settings` (environment) as the API and the workers.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("admin", help="service administration: users, database, storage")
    actions = parser.add_subparsers(dest="action", required=True, parser_class=type(parser))
    create = actions.add_parser("create-user", help="create a user and print a new API token (last line)")
    create.add_argument("name", help="user name (letters, digits, _ . @ -)")
    create.add_argument("--admin", action="store_true", help="give the user the admin role")
    create.set_defaults(run=create_user)
    revoke = actions.add_parser("revoke-tokens", help="revoke every API token of a user (disables them)")
    revoke.add_argument("name", help="user name")
    revoke.set_defaults(run=revoke_tokens)
    actions.add_parser("migrate", help="upgrade the database to the newest schema").set_defaults(run=migrate)
    gc = actions.add_parser("gc", help="remove stored blobs that nothing references")
    gc.add_argument("--older-than-s", type=float, default=3600.0, help="keep blobs younger than this")
    gc.set_defaults(run=collect_garbage)


def create_user(args: argparse.Namespace) -> int:
    import re

    from backend import crud
    from backend.core.config import get_settings
    from backend.db import migrate as upgrade
    from backend.db import session_factory
    from worker.engine.errors import InputError

    if not re.fullmatch(r"[A-Za-z0-9_.@-]{1,64}", args.name):
        raise InputError(f"user name {args.name!r} must be 1-64 letters, digits or _ . @ -")
    settings = get_settings()
    upgrade(settings)
    with session_factory(settings)() as session:
        try:
            user, token = crud.create_user(session, settings, args.name, args.admin)
        except crud.NameTaken as error:
            raise InputError(str(error)) from error
    role = "admin" if user.is_admin else "user"
    print(f"created {role} {user.name!r} (id {user.id}); API token (shown once):")
    print(token)
    return 0


def revoke_tokens(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from backend import crud
    from backend.core.config import get_settings
    from backend.db import migrate as upgrade
    from backend.db import session_factory
    from backend.models import User
    from worker.engine.errors import InputError

    settings = get_settings()
    upgrade(settings)
    with session_factory(settings)() as session:
        user = session.scalar(select(User).where(User.name == args.name))
        if user is None:
            raise InputError(f"no user named {args.name!r}")
        count = crud.revoke_tokens(session, user.id)
    print(f"revoked {count} token(s) of {args.name!r}")
    return 0


def migrate(_args: argparse.Namespace) -> int:
    from backend.core.config import get_settings
    from backend.db import migrate as upgrade

    settings = get_settings()
    upgrade(settings)
    print(f"database at {settings.resolved_database_url.split('@')[-1]} is up to date")
    return 0


def collect_garbage(args: argparse.Namespace) -> int:
    from backend.blob_gc import collect_unreferenced_blobs
    from backend.core.config import get_settings

    removed = collect_unreferenced_blobs(get_settings(), args.older_than_s)
    print(f"removed {len(removed)} unreferenced blob(s)")
    return 0
