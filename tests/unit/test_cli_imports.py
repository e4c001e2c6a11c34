"""Start-up: each ``drivebench`` command imports only what it uses (issue 14).

Every case runs the command in a fresh interpreter (``service.cli.main``, as the console script
does) and looks at ``sys.modules`` afterwards: what a command loads, every call of it pays for.
``--help`` and ``sim params`` need neither numpy nor the web, database or CAN stacks; the
simulator and the engine never need ``scipy.signal`` (0.5-1.4 s to import) on these paths; a run
without a server never loads SQLAlchemy or FastAPI.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: the modules no light command may load
HEAVY = ("scipy.signal", "fastapi", "starlette", "sqlalchemy", "can", "cantools", "pandas")

PROBE = """
import contextlib, io, json, sys
from service.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
    try:
        code = main(sys.argv[1:])
    except SystemExit as exc:
        code = exc.code
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""

SMALL_MAP = """\
name: small_map
version: 1
steps:
  - type: set_decoupling
    mode: p12
  - type: efficiency_map
    speeds_rpm: {start: 500, stop: 1000, step: 500}
    torques_nm: {start: 10, stop: 10, step: 10}
    quadrants: [motoring]
    measure: {window_s: 1}
"""


def loaded(*argv: str, cwd: Path) -> tuple[object, set[str]]:
    """Exit code and ``sys.modules`` of ``drivebench ARGV`` in a fresh interpreter."""
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    return result["code"], set(result["modules"])


def heavy_in(modules: set[str], extra: tuple[str, ...] = ()) -> list[str]:
    return [name for name in (*HEAVY, *extra) if name in modules]


@pytest.mark.parametrize(
    "argv", [("--help",), ("sim", "params"), ("sim", "params", "--yaml")], ids=" ".join
)
def test_help_and_sim_params_load_neither_numpy_nor_any_stack(
    argv: tuple[str, ...], tmp_path: Path
) -> None:
    code, modules = loaded(*argv, cwd=tmp_path)
    assert code == 0
    assert heavy_in(modules, ("numpy", "scipy", "pydantic", "uvicorn", "alembic")) == []


def test_sim_hold_and_rga_do_not_load_scipy_signal_or_a_stack(tmp_path: Path) -> None:
    csv = tmp_path / "hold.csv"
    hold = ("sim", "hold", "--speed-rpm", "1000", "--torque-nm", "20", "--duration-s", "3")
    code, modules = loaded(*hold, "--csv", str(csv), cwd=tmp_path)
    assert code == 0 and csv.exists()
    assert "sim.model" in modules  # it did simulate
    assert heavy_in(modules, ("pydantic",)) == []
    code, modules = loaded("sim", "rga", "--freq-hz", "1", "10", cwd=tmp_path)
    assert code == 0
    assert heavy_in(modules, ("pydantic",)) == []


def test_run_without_a_server_loads_no_database_web_or_can_stack(tmp_path: Path) -> None:
    sequence, csv = tmp_path / "small_map.yaml", tmp_path / "points.csv"
    sequence.write_text(SMALL_MAP)
    code, modules = loaded("run", str(sequence), "--csv", str(csv), "--no-progress", cwd=tmp_path)
    assert code == 0, "the run did not complete"
    assert len(csv.read_text().splitlines()) == 3  # header and two points
    assert "service.engine.steady" in modules  # it judged steady state
    assert heavy_in(modules, ("uvicorn", "alembic")) == []


def test_preview_loads_no_database_web_or_can_stack(tmp_path: Path) -> None:
    code, modules = loaded("preview", "efficiency_map", cwd=tmp_path)
    assert code == 0
    assert heavy_in(modules, ("uvicorn", "alembic")) == []


def test_serve_api_process_loads_neither_engine_nor_simulator_nor_scipy(tmp_path: Path) -> None:
    """What ``drivebench serve`` imports to serve HTTP and start workers (they load the rest)."""
    probe = (
        "import json, sys\n"
        "import service.commands.serve, service.commands.workers, service.api.app\n"
        "import service.composition, service.store.migrations\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    modules = set(json.loads(proc.stdout))
    assert "fastapi" in modules  # it is the web process
    unwanted = ("scipy", "can", "cantools", "pandas", "sim.model", "service.engine.runner")
    assert [name for name in unwanted if name in modules] == []
