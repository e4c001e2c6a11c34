"""Exit 0 if the test PostgreSQL server answers, else print why and exit 1 (used by tests/run)."""

from __future__ import annotations

import os
import sys

import sqlalchemy as sa

URL = os.environ.get(
    "DRIVEBENCH_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


def main() -> int:
    try:
        engine = sa.create_engine(URL, connect_args={"connect_timeout": 5})
        with engine.connect() as conn:
            version = conn.execute(sa.text("select version()")).scalar_one()
    except Exception as exc:
        print(f"PostgreSQL at {URL} is not reachable: {exc}", file=sys.stderr)
        return 1
    print(f"   {str(version).split(',')[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
