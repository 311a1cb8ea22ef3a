"""The wheel works as a user gets it: built from the tree, installed into a fresh virtual
environment, and run from outside the checkout.

An editable install hides a module left out of the package list; this test does not. The new
environment gets the wheel itself with ``--no-deps``; its third-party dependencies are lent
from this environment's site-packages through a ``.pth`` path (a path line, so this
environment's editable-install hook is *not* run: the project's code can only come from the
wheel, which the test checks).
"""

from __future__ import annotations

import json
import os
import subprocess
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def builder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The python of a venv that has nothing but pip: a wheel is built as a user builds it.
    This environment's packages stay out of the build, which sees only its declared
    requirements (mypyc finds the libraries it compiles against in the interpreter's site,
    so a build by this environment's pip would see numpy and python-can whether they are
    declared or not)."""
    builder = tmp_path_factory.mktemp("builder") / "venv"
    venv.EnvBuilder(with_pip=True).create(builder)
    return builder / "bin" / "python"


def build_wheel(builder: Path, out: Path, **env_changes: str) -> Path:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(env_changes)
    subprocess.run(
        [str(builder), "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q", "-w", str(out)],
        check=True, capture_output=True, text=True, timeout=900, env=env,
    )  # fmt: skip
    (wheel,) = out.glob("rda_gateway-*.whl")
    return wheel


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory, builder: Path) -> Path:
    """The bin folder of a fresh venv holding only the built wheel (plus lent dependencies)."""
    base = tmp_path_factory.mktemp("wheel")
    wheel = build_wheel(builder, base / "dist")
    env_dir = base / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    purelib = Path(
        sysconfig.get_path("purelib", vars={"base": str(env_dir), "platbase": str(env_dir)})
    )
    (purelib / "lent-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    python = env_dir / "bin" / "python"
    subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)],
        check=True, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    return env_dir / "bin"


def run(bin_dir: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["MPLBACKEND"] = "Agg"
    return subprocess.run(
        [str(bin_dir / "rda"), *args], cwd=cwd, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip


def test_the_code_comes_from_the_wheel(installed: Path, tmp_path: Path) -> None:
    out = subprocess.run(
        [str(installed / "python"), "-c",
         "import rda, gateway, dbc, controller_design, busnode; "
         "print(rda.__file__); print(gateway.__file__)"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    for line in out.stdout.split():
        assert str(installed.parent) in line, out.stdout
    tools = subprocess.run(
        [str(installed / "python"), "-c", "import tools.hil"], cwd=tmp_path,
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert tools.returncode != 0, "the HIL provisioner must not ship in the wheel"


def test_the_wheel_runs_its_compiled_node_modules(installed: Path, tmp_path: Path) -> None:
    """setup.py compiles the node modules into the wheel where it can (a C compiler and
    Python.h here), and the installed copy then loads them from there; RDA_COMPILED=0 still
    runs its sources."""
    from tools.compile import compiler_missing

    probe = (
        "import dbc.codec, gateway.node, rda_base.compiled as c; "
        "print(c.STATUS); print(dbc.codec.__file__); print(gateway.node.__file__)"
    )
    dropped = ("PYTHONPATH", "VIRTUAL_ENV", "RDA_COMPILED")
    env = {k: v for k, v in os.environ.items() if k not in dropped}

    def status(**extra: str) -> list[str]:
        out = subprocess.run(
            [str(installed / "python"), "-c", probe], cwd=tmp_path, env={**env, **extra},
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        return out.stdout.splitlines()

    packaged = str(installed.parent / "lib")
    if compiler_missing():  # no compiler where the wheel was built: it holds the sources only
        assert status()[0].startswith("not built"), status()
    else:
        state, *files = status()
        assert state == "compiled"
        for file in files:
            assert file.startswith(packaged) and "/rda_base/mypyc/" in file, file
            assert file.endswith(".so"), file
    state, *files = status(RDA_COMPILED="0")
    assert state == "off (RDA_COMPILED=0)"
    assert all(file.endswith(".py") for file in files), files


def test_simulate_compare_fig10(installed: Path, tmp_path: Path) -> None:
    out = run(installed, tmp_path, "simulate", "--compare", "fig10", "--plot", "c.png")
    assert out.returncode == 0, out.stderr
    assert "proposed" in out.stdout and (tmp_path / "c.png").stat().st_size > 0


@pytest.mark.design
def test_design_json(installed: Path, tmp_path: Path) -> None:
    pytest.importorskip("slycot")
    out = run(installed, tmp_path, "design", "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["variant"] == "leadlag"


def test_run_on_the_virtual_bus(installed: Path, tmp_path: Path) -> None:
    out = run(
        installed, tmp_path, "run", "--transport", "virtual", "--scenario", "fig10",
        "--log", "fig10.log", "--summary-json", "s.json",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["departed"] is False
    assert (tmp_path / "fig10.log").stat().st_size > 0


def test_hil_outside_a_checkout_says_so(installed: Path, tmp_path: Path) -> None:
    out = run(installed, tmp_path, "hil", "--out", "x")
    assert out.returncode == 2
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "checkout" in lines[0], out.stderr


def test_a_wheel_built_without_a_c_compiler_is_pure_and_says_so(
    builder: Path, tmp_path: Path
) -> None:
    """No compiler on the builder's PATH (an empty folder): the build warns, the wheel holds
    no extension module and is tagged for any platform (py3-none-any), and its copy says
    why it runs the sources."""
    import zipfile

    empty = tmp_path / "no-compiler"
    empty.mkdir()
    wheel = build_wheel(builder, tmp_path / "dist", PATH=str(empty))
    assert wheel.name.endswith("-py3-none-any.whl"), wheel.name
    with zipfile.ZipFile(wheel) as whl:
        names = whl.namelist()
    assert "rda_base/compiled.py" in names
    assert not [n for n in names if n.endswith(".so") or "/mypyc/" in n]
    from rda_base.compiled import check_build

    unpacked = tmp_path / "unpacked"
    with zipfile.ZipFile(wheel) as whl:
        whl.extractall(unpacked)
    status, _ = check_build(unpacked / "rda_base" / "mypyc", unpacked)
    assert "built without a C compiler" in status
