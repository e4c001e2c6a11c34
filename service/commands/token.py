"""``drivebench token create|list|revoke``: API tokens (only their SHA-256 is stored).

Each change is audited like one made through the API, in the same transaction: the actor is
``cli:<user>@<host>`` with role ``cli``, the request id ``cli-<random>``.
"""

from __future__ import annotations

import argparse
import getpass
import logging
import re
import socket
import sys
import uuid
from datetime import timedelta
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.store import Repository
    from service.store.tokens import TokenAdmin

EXIT_DATABASE = 3

_DURATION = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([smhdw]?)\s*$")
_UNIT_S = {"": 1, "s": 1, "m": 60, "h": 3600, "d": 86400, "w": 7 * 86400}


def parse_lifetime(text: str) -> timedelta:
    """``90d``, ``12h``, ``30m``, ``45s``, ``2w`` or plain seconds, as a ``timedelta``."""
    match = _DURATION.match(text)
    if match is None:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a duration: give a number with s, m, h, d or w (e.g. 90d, 12h)"
        )
    value = float(match.group(1)) * _UNIT_S[match.group(2)]
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a token must live longer than 0 s")
    return timedelta(seconds=value)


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
        choices=("viewer", "operator", "admin", "engineer"),
        help="viewer: read; operator: also start/pause/resume/abort/stop; admin: also tokens "
        "and bench policy; engineer: also approve sequences and release reports",
    )
    create.add_argument("--name", help="a unique name for the token (default: role-random)")
    create.add_argument(
        "--expires-in",
        type=parse_lifetime,
        metavar="DURATION",
        help="the token stops working this long from now: 90d, 12h, 30m, 45s, 2w (default: it "
        "never expires)",
    )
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
        connect,
        tokens,
    )
    from service.store.migrations import migrate
    from service.store.tables import utcnow
    from service.store.tokens import TokenAdmin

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
    by = TokenAdmin(_cli_actor(), "cli", f"cli-{uuid.uuid4().hex}")
    if args.token_action == "create":
        return _create(repo, by, args)
    if args.token_action == "list":
        with repo.reading() as s:
            rows, until = tokens.list_tokens(s), tokens.expiries(s)
        now = utcnow()
        for t in rows:
            expires = until.get(t.name)
            if not t.active:
                state = f"revoked {t.revoked_at:%Y-%m-%d %H:%M}"
            elif expires is not None and expires <= now:
                state = f"expired {expires:%Y-%m-%d %H:%M}"
            else:
                state = "active"
            used = f"{t.last_used_at:%Y-%m-%d %H:%M}" if t.last_used_at else "never"
            ends = f"{expires:%Y-%m-%d %H:%M} UTC" if expires else "never"
            print(f"{t.name}\t{t.role}\t{state}\tlast used {used}\texpires {ends}")
        return 0
    try:
        with repo.transaction() as s:
            row = tokens.withdraw_token(s, by, args.name)
    except NotFound as exc:
        _refused(repo, by, "revoke_token", args.name, str(exc))
        print(f"drivebench token: {exc}", file=sys.stderr)
        return 2
    print(f"token {row.name!r} revoked (the service refuses it within a second)", file=sys.stderr)
    return 0


def _cli_actor() -> str:
    try:
        user = getpass.getuser()
    except Exception:  # no login name (a container without a passwd entry)
        user = "unknown"
    return f"cli:{user}@{socket.gethostname()}"


def _create(repo: Repository, by: TokenAdmin, args: argparse.Namespace) -> int:
    from sqlalchemy.exc import IntegrityError

    from service.store import TokenNameTaken, tokens

    try:
        expires_at = tokens.expiry(args.expires_in)
    except ValueError as exc:
        print(f"drivebench token: --expires-in {exc}", file=sys.stderr)
        return 2
    try:
        with repo.transaction() as s:
            secret, row = tokens.issue_token(s, by, args.role, args.name, expires_at=expires_at)
    except (TokenNameTaken, IntegrityError):
        taken = TokenNameTaken(args.name or args.role)
        _refused(repo, by, "create_token", args.name, str(taken))
        print(f"drivebench token: {taken}", file=sys.stderr)
        return 2
    print(secret)
    until = f"; it expires {expires_at:%Y-%m-%d %H:%M} UTC" if expires_at else ""
    print(
        f"token {row.name!r} (role {row.role}) created{until}; it is shown only this once. "
        f"Send it as 'Authorization: Bearer <token>'.",
        file=sys.stderr,
    )
    return 0


def _refused(repo: Repository, by: TokenAdmin, action: str, name: str | None, why: str) -> None:
    from service.store import tokens

    try:
        with repo.transaction() as s:
            tokens.refuse_change(s, by, action, name, why)
    except Exception as exc:  # the refusal itself is what the operator must see
        print(f"drivebench token: could not audit the refusal: {exc}", file=sys.stderr)
