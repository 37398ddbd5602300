"""Repository contracts: the README's commands, CI, lint and types."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = text.split("```bash\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def test_readme_opens_with_two_commands() -> None:
    cmds = _readme_commands()
    assert len(cmds) == 2
    assert "testbed run" in cmds[0] or "testbed battery" in cmds[0]
    assert "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command() -> None:
    ci = (ROOT / ".ci" / "run").read_text()
    assert _readme_commands()[1] in ci


def test_ruff_clean() -> None:
    res = subprocess.run([str(BIN / "ruff"), "check", "."], cwd=ROOT, capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_mypy_clean() -> None:
    res = subprocess.run([str(BIN / "mypy")], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_only_sumo_module_imports_libsumo() -> None:
    offenders = [p for p in (ROOT / "testbed").rglob("*.py")
                 if "import libsumo" in p.read_text() and p.name != "sumo.py"]
    assert offenders == []


def test_only_control_imports_casadi() -> None:
    offenders = [p for p in (ROOT / "testbed").rglob("*.py")
                 if ("import casadi" in p.read_text() or "from casadi" in p.read_text())
                 and "control" not in p.parts]
    assert offenders == []


def test_only_predict_imports_torch() -> None:
    offenders = [p for p in (ROOT / "testbed").rglob("*.py")
                 if ("import torch" in p.read_text() or "from torch" in p.read_text())
                 and "predict" not in p.parts]
    assert offenders == []


def test_only_highway_module_imports_highway_env() -> None:
    offenders = [p for p in (ROOT / "testbed").rglob("*.py")
                 if ("import highway_env" in p.read_text() or "from highway_env" in p.read_text())
                 and p.relative_to(ROOT).as_posix() != "testbed/sim/highway.py"]
    assert offenders == []
