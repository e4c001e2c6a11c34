"""A measured point is defined once (``PointRecord``): add a field there, in one edit, and every
output has it: the database row, the API model (and the OpenAPI schema), the live stream, the
CSV export and ``drivebench run --json``.

The test does exactly that edit, in a copy of the packages, and runs the service from the copy in
a subprocess (a real SQLite file, the real simulator, the app through its test client).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: the one edit: a new measured quantity, with a default (points stored before it still load)
NEW_FIELD = (
    '    ripple_nm: float = quantity("torque ripple, peak to peak", unit="N m", default=0.125)\n'
)
ANCHOR = "    evidence: dict[str, Any] = quantity(\n"

CHECK = textwrap.dedent(
    """
    import csv, io, json, sys
    from pathlib import Path

    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.cli import main
    from service.settings import Settings
    from service.store import Repository, connect
    from service.store.migrations import migrate
    from service.worker import Worker

    tmp = Path(sys.argv[1])
    url = f"sqlite:///{tmp / 'db.sqlite3'}"
    migrate(url)
    _engine, sessions = connect(url)
    repo = Repository(sessions)
    token = repo.create_token("operator", "alice")[0]
    app = create_app(Settings(database_url=url, start_workers=False), repo=repo)
    auth = {"Authorization": f"Bearer {token}"}
    doc = {"name": "two", "version": 1, "steps": [
        {"type": "efficiency_map", "speeds_rpm": [800], "torques_nm": [10, 20]}]}
    found = {}
    with TestClient(app) as client:
        run = client.post("/runs", headers=auth, json={"bench": "sim-1", "sequence": doc}).json()
        slot = app.state.services.benches["sim-1"]
        assert Worker(slot, repo).run_next()
        points = client.get(f"/runs/{run['id']}/points", headers=auth).json()
        found["api"] = [p["ripple_nm"] for p in points]
        with client.stream("GET", f"/runs/{run['id']}/stream", headers=auth) as r:
            lines = [line for line in r.iter_lines() if line.startswith("data:")]
        streamed = [json.loads(line[5:]) for line in lines]
        found["stream"] = [m["ripple_nm"] for m in streamed if "ripple_nm" in m]
        text = client.get(f"/runs/{run['id']}/efficiency-map.csv", headers=auth).text
        found["csv"] = [float(r["ripple_nm"]) for r in csv.DictReader(io.StringIO(text))]
        schema = client.get("/openapi.json").json()["components"]["schemas"]["PointPublic"]
        found["openapi"] = schema["properties"]["ripple_nm"]["description"]
    with sessions() as s:
        from sqlalchemy import text as sql
        rows = [r for r in s.execute(sql("SELECT record FROM points")).scalars()]
    found["db"] = [json.loads(r)["ripple_nm"] if isinstance(r, str) else r["ripple_nm"]
                   for r in rows]
    seq = tmp / "two.json"
    seq.write_text(json.dumps(doc))
    code = main(["run", str(seq), "--csv", str(tmp / "run.csv"), "--json", str(tmp / "run.json"),
                 "--no-progress"])
    assert code == 0, code
    report = json.loads((tmp / "run.json").read_text())
    found["run_json"] = [p["ripple_nm"] for p in report["points"]]
    with (tmp / "run.csv").open() as f:
        found["run_csv"] = [float(r["ripple_nm"]) for r in csv.DictReader(f)]
    print(json.dumps(found))
    """
)


def test_a_field_added_to_the_point_reaches_every_output(tmp_path: Path) -> None:
    copy = tmp_path / "src"
    for package in ("sim", "sequences", "service", "migrations"):
        shutil.copytree(
            ROOT / package, copy / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    records = copy / "service" / "engine" / "records.py"
    text = records.read_text()
    assert ANCHOR in text, "the point definition moved: update this test's anchor"
    records.write_text(text.replace(ANCHOR, NEW_FIELD + ANCHOR, 1))
    script = tmp_path / "check.py"
    script.write_text(CHECK)
    env = {
        **os.environ,
        "PYTHONPATH": str(copy),
        "DRIVEBENCH_MIGRATIONS_DIR": str(copy / "migrations"),
    }
    done = subprocess.run(
        [sys.executable, str(script), str(tmp_path)],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    import json

    found = json.loads(done.stdout.strip().splitlines()[-1])
    assert found.pop("openapi") == "torque ripple, peak to peak (N m)"
    for output, values in found.items():
        assert values == [0.125, 0.125], output
