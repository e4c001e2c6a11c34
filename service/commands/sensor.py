"""``drivebench sensor add|list``: a bench's calibration records (``service.store.sensors``).

The same as ``POST`` / ``GET /benches/{id}/sensors``, from a shell on a host with the database.
A registration is audited like one made through the API, in the same transaction: the actor is
``cli:<user>@<host>`` with role ``cli``.
"""

from __future__ import annotations

import argparse
import json
import sys
import uuid
from datetime import date
from typing import Any

from service.commands.token import EXIT_DATABASE, _cli_actor

CHANNELS = ("torque_nm", "speed_rpm", "dc_voltage_v", "dc_current_a")
#: the error bounds a certificate states, as options (``service.bench.sensors.SensorSpec``)
TERMS = (
    ("offset", "zero error bound, in the channel's unit"),
    ("gain_error", "relative gain error bound (0.001 = 0.1 %% of reading)"),
    ("drift_per_h", "zero drift bound, in the channel's unit per hour"),
    ("accuracy_class_pct", "maximum permissible error, %% of --full-scale"),
    ("full_scale", "the full scale the class refers to, in the channel's unit"),
    ("resolution", "the sensor's own step, in the channel's unit"),
)


def _date(text: str) -> date:
    try:
        return date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a date: give YYYY-MM-DD") from None


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "sensor",
        help="register or list a bench's sensors and calibration certificates",
        description="Calibration records: a run on a bench whose sensor is past its due date "
        "is refused (or, with calibration_policy: deviation, runs with a recorded deviation).",
    )
    p.add_argument(
        "--database-url",
        help="SQLAlchemy URL (default: DRIVEBENCH_DATABASE_URL or sqlite:///drivebench.db)",
    )
    actions = p.add_subparsers(dest="sensor_action", metavar="ACTION", required=True)
    add = actions.add_parser("add", help="register a sensor (it retires the channel's previous)")
    add.add_argument("bench", help="the bench id, e.g. sim-1")
    add.add_argument("--channel", required=True, choices=CHANNELS)
    add.add_argument("--serial", required=True)
    add.add_argument("--certificate", required=True, help="the calibration certificate's reference")
    add.add_argument("--calibrated-on", required=True, type=_date, metavar="YYYY-MM-DD")
    add.add_argument("--due-on", required=True, type=_date, metavar="YYYY-MM-DD")
    add.add_argument("--model", default="", help="make and type, e.g. 'T40B 100 N m'")
    for name, text in TERMS:
        add.add_argument(f"--{name.replace('_', '-')}", type=float, default=0.0, help=text)
    listing = actions.add_parser("list", help="list the bench's sensors")
    listing.add_argument("bench")
    listing.add_argument("--all", action="store_true", help="also the retired records")
    listing.add_argument("--json", action="store_true", help="JSON instead of a table")
    for sub in (add, listing):
        sub.add_argument("--database-url", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from service.settings import Settings
    from service.store import (
        DatabaseUnavailable,
        MigrationsNotFound,
        NotFound,
        Repository,
        audit,
        connect,
    )
    from service.store import sensors as store
    from service.store.migrations import migrate
    from service.store.tables import utcnow

    try:
        url = args.database_url or Settings().database_url
    except Exception as exc:  # pydantic's ValidationError / SettingsError: say it plainly
        print(f"drivebench sensor: invalid DRIVEBENCH_* settings: {exc}", file=sys.stderr)
        return 2
    try:
        migrate(url)
        _engine, sessions = connect(url)
    except (DatabaseUnavailable, MigrationsNotFound) as exc:
        print(f"drivebench sensor: {exc}", file=sys.stderr)
        return EXIT_DATABASE
    repo = Repository(sessions)
    today = utcnow().date()
    if args.sensor_action == "list":
        try:
            with repo.reading() as s:
                repo.get_bench(args.bench)
                rows = store.list_sensors(s, args.bench, include_retired=args.all)
        except NotFound as exc:
            print(f"drivebench sensor: {exc}", file=sys.stderr)
            return 2
        if args.json:
            out = [{**r.to_dict(), "past_due": r.past_due(today)} for r in rows]
            print(json.dumps(out, indent=2))
            return 0
        for r in rows:
            state = "PAST DUE" if r.past_due(today) else "in date"
            retired = f"\tretired {r.retired_at:%Y-%m-%d}" if r.retired_at else ""
            print(
                f"{r.id}\t{r.channel}\t{r.serial}\t{r.certificate}\tcalibrated {r.calibrated_on}"
                f"\tdue {r.due_on} ({state}){retired}"
            )
        return 0
    actor = _cli_actor()
    terms = {name: getattr(args, name) for name, _ in TERMS}
    try:
        with repo.transaction() as s:
            row = store.register_sensor(
                s,
                args.bench,
                channel=args.channel,
                serial=args.serial,
                certificate=args.certificate,
                calibrated_on=args.calibrated_on,
                due_on=args.due_on,
                terms=terms,
                model=args.model,
                by=actor,
            )
            audit.add_audit(
                s,
                "register_sensor",
                "allowed",
                actor_name=actor,
                actor_role="cli",
                target=f"bench {args.bench}",
                detail=f"sensor {row.id}: {row.channel} serial {row.serial}, due {row.due_on}",
                request_id=f"cli-{uuid.uuid4().hex}",
            )
    except (NotFound, store.InvalidSensor, ValueError) as exc:
        print(f"drivebench sensor: {exc}", file=sys.stderr)
        return 2
    print(
        f"sensor {row.id} registered on {args.bench}: {row.channel}, serial {row.serial}, "
        f"certificate {row.certificate}, due {row.due_on}",
        file=sys.stderr,
    )
    return 0
