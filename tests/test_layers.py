"""The import-linter contract in pyproject.toml holds, and it would catch an upward import.

The mutation test copies the tree, adds one import that breaks a layer (the wire contract
importing the command line, a node importing the other node, the runtime importing the
design toolchain) and checks that ``lint-imports`` then fails, naming the contract.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = (
    "rda", "controller_design", "gateway", "vehicle_sim", "dbc", "busnode", "vehicle_model",
    "timing", "rda_base",
)  # fmt: skip
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_imports(tree: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],
        cwd=tree,
        env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=300,
    )


def copy_tree(dest: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def test_the_contract_is_kept() -> None:
    out = lint_imports(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


@pytest.mark.parametrize(
    ("module", "bad_import", "contract"),
    [
        ("dbc/frames.py", "import rda.cli", "Layers"),
        ("rda_base/units.py", "import dbc.codec", "Layers"),
        ("gateway/inputs.py", "import vehicle_sim.simulator", "Layers"),
        ("vehicle_sim/actuator.py", "import gateway.control_law", "Layers"),
        ("gateway/controller.py", "import controller_design.design", "design toolchain"),
        ("gateway/controller.py", "import control", "design toolchain"),
        ("vehicle_sim/plant.py", "import scipy.linalg", "node path"),
        ("dbc/codec.py", "import matplotlib", "node path"),
    ],
)
def test_an_import_against_the_layers_fails(
    tmp_path: Path, module: str, bad_import: str, contract: str
) -> None:
    tree = copy_tree(tmp_path)
    path = tree / module
    path.write_text(path.read_text() + f"\n{bad_import}  # the mutation\n")
    out = lint_imports(tree)
    assert out.returncode != 0, out.stdout
    assert "BROKEN" in out.stdout and contract in out.stdout, out.stdout
