"""The report and MDF4 commands load their renderers only when they write: ``drivebench
--help`` and their own ``--help`` pay for neither asammdf (with pandas) nor fpdf2 nor
matplotlib (``tests/unit/test_cli_imports.py``'s probe, in a fresh interpreter)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.unit.test_cli_imports import HEAVY, heavy_in, loaded

RENDERERS = ("asammdf", "fpdf", "matplotlib", "pypdf", "numpy")


@pytest.mark.parametrize(
    "argv", [("--help",), ("report", "--help"), ("mdf", "--help")], ids=" ".join
)
def test_help_loads_no_renderer(argv: tuple[str, ...], tmp_path: Path) -> None:
    code, modules = loaded(*argv, cwd=tmp_path)
    assert code == 0
    assert heavy_in(modules, RENDERERS) == []
    assert "service.commands.report" in modules and "service.commands.mdf" in modules
    assert not set(HEAVY) & modules
