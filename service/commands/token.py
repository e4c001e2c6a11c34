"""``drivebench token create|list|revoke``: API tokens (only their SHA-256 is stored)."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

EXIT_DATABASE = 3


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "token",
        help="create, list or revoke API tokens",
        description="API tokens for the HTTP service. The secret is printed once, never stored.",
    )
    p.add_argument(
        "--database-url",
        help="SQLAlchemy URL (default: DRIVEBENCH_DATABASE_URL or sqlite:///drivebench.db)",
    )
    actions = p.add_subparsers(dest="token_action", metavar="ACTION", required=True)
    create = actions.add_parser("create", help="create a token and print it once")
    create.add_argument(
        "--role",
        required=True,
        choices=("viewer", "operator", "admin"),
        help="viewer: read; operator: also start/pause/resume/abort/stop; admin: also tokens",
    )
    create.add_argument("--name", help="a unique name for the token (default: role-random)")
    actions.add_parser("list", help="list tokens (names and roles, never secrets)")
    revoke = actions.add_parser("revoke", help="revoke a token by name")
    revoke.add_argument("name")
    for sub in (create, actions.choices["list"], revoke):
        sub.add_argument("--database-url", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    # Alembic logs its plugin set-up and each step at INFO: not news to an operator
    logging.getLogger("alembic").setLevel(logging.WARNING)
    from service.settings import Settings
    from service.store import (
        DatabaseUnavailable,
        MigrationsNotFound,
        NotFound,
        Repository,
        TokenNameTaken,
        connect,
    )
    from service.store.migrations import migrate

    if args.database_url:
        url = args.database_url
    else:
        try:
            url = Settings().database_url
        except Exception as exc:  # pydantic's ValidationError / SettingsError: say it plainly
            print(f"drivebench token: invalid DRIVEBENCH_* settings: {exc}", file=sys.stderr)
            return 2
    try:
        migrate(url)
        _engine, sessions = connect(url)
    except (DatabaseUnavailable, MigrationsNotFound) as exc:
        print(f"drivebench token: {exc}", file=sys.stderr)
        return EXIT_DATABASE
    repo = Repository(sessions)
    if args.token_action == "create":
        try:
            secret, row = repo.create_token(args.role, args.name)
        except TokenNameTaken as exc:
            print(f"drivebench token: {exc}", file=sys.stderr)
            return 2
        print(secret)
        print(
            f"token {row.name!r} (role {row.role}) created; it is shown only this once. "
            f"Send it as 'Authorization: Bearer <token>'.",
            file=sys.stderr,
        )
        return 0
    if args.token_action == "list":
        for t in repo.list_tokens():
            state = "active" if t.active else f"revoked {t.revoked_at:%Y-%m-%d %H:%M}"
            used = f"{t.last_used_at:%Y-%m-%d %H:%M}" if t.last_used_at else "never"
            print(f"{t.name}\t{t.role}\t{state}\tlast used {used}")
        return 0
    try:
        row = repo.revoke_token(args.name)
    except NotFound as exc:
        print(f"drivebench token: {exc}", file=sys.stderr)
        return 2
    print(f"token {row.name!r} revoked", file=sys.stderr)
    return 0
