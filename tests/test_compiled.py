"""rda_base/compiled.py: the mypyc build runs only while it matches its sources, and runs them
the same: the same answers bit for bit, and its frozen dataclasses pickle and copy.

The build itself is ``make compiled`` (the Makefile makes it before the suite and sets
``RDA_COMPILED=1``, so a missing or stale build fails these tests there instead of skipping).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rda_base import compiled
from rda_base.compiled import BUILD_DIR, MODULES, ROOT, check_build, interpreter_tag, source_hashes

BUILT = check_build(BUILD_DIR, ROOT)[0] == "compiled"
needs_build = pytest.mark.skipif(
    not BUILT and os.environ.get(compiled.ENV) != "1",
    reason=f"no current mypyc build ({check_build(BUILD_DIR, ROOT)[0]}): make compiled",
)


def fresh(code: str, *, compiled_env: str | None = None) -> str:
    """``code``'s stdout in a fresh interpreter (``RDA_COMPILED`` as given, or unset)."""
    env = {k: v for k, v in os.environ.items() if k != compiled.ENV}
    if compiled_env is not None:
        env[compiled.ENV] = compiled_env
    done = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", code],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def fake_build(tmp_path: Path, **changes: object) -> tuple[Path, Path]:
    """A build folder whose manifest lists two sources copied into a root, and their files."""
    root = tmp_path / "root"
    for m in ("dbc.e2e", "gateway.modes"):
        path = compiled.source_path(m, root)
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(compiled.source_path(m), path)
    build = tmp_path / "build"
    (build / "dbc").mkdir(parents=True)
    (build / "dbc" / "e2e.so").write_bytes(b"")
    manifest: dict[str, object] = {
        "interpreter": interpreter_tag(),
        "sources": source_hashes(["dbc.e2e", "gateway.modes"], root),
        "files": {"dbc.e2e": "dbc/e2e.so"},
    }
    manifest.update(changes)
    (build / "manifest.json").write_text(json.dumps(manifest))
    return build, root


def test_a_build_of_these_sources_is_used(tmp_path: Path) -> None:
    build, root = fake_build(tmp_path)
    status, files = check_build(build, root)
    assert status == "compiled"
    assert files == {"dbc.e2e": build / "dbc" / "e2e.so"}


def test_one_edited_source_disables_the_whole_build(tmp_path: Path) -> None:
    build, root = fake_build(tmp_path)
    source = compiled.source_path("gateway.modes", root)
    source.write_text(source.read_text() + "\n# edited\n")
    status, files = check_build(build, root)
    assert files == {}
    assert status.startswith("stale: gateway.modes changed")


def test_no_build_and_a_foreign_build_are_not_used(tmp_path: Path) -> None:
    assert check_build(tmp_path / "nothing", ROOT) == ("not built (make compiled)", {})
    # an installed copy has no Makefile to run: it says what its wheel was built without
    status, files = check_build(tmp_path / "nothing", tmp_path)
    assert status.startswith("not built (a wheel of the sources") and files == {}
    build, root = fake_build(tmp_path, interpreter="cpython-39-linux-x86_64")
    status, files = check_build(build, root)
    assert files == {} and status.startswith("built for cpython-39-linux-x86_64")
    (build / "manifest.json").write_text("{not json")
    status, files = check_build(build, root)
    assert files == {} and status.startswith("unreadable manifest")


def test_a_missing_extension_is_an_incomplete_build(tmp_path: Path) -> None:
    build, root = fake_build(tmp_path)
    (build / "dbc" / "e2e.so").unlink()
    status, files = check_build(build, root)
    assert files == {} and status.startswith("incomplete build")


def test_a_stale_build_runs_the_sources_and_warns_when_asked_for(tmp_path: Path) -> None:
    build, root = fake_build(tmp_path)
    source = compiled.source_path("dbc.e2e", root)
    source.write_text(source.read_text() + "\n# edited\n")
    code = f"""
import pathlib, warnings, rda_base.compiled as c
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    c.install(pathlib.Path({str(build)!r}), pathlib.Path({str(root)!r}))
import dbc.e2e
print(c.STATUS); print(dbc.e2e.__file__); print([str(x.message) for x in w])
"""
    status, path, warned = fresh(code, compiled_env="1").splitlines()
    assert status.startswith("stale: dbc.e2e changed")
    assert path.endswith("dbc/e2e.py")
    assert "RDA_COMPILED=1 but the compiled modules cannot be used: stale" in warned


def test_rda_compiled_0_runs_the_sources() -> None:
    out = fresh("import gateway.node, rda_base.compiled as c; print(c.STATUS)", compiled_env="0")
    assert out.strip() == "off (RDA_COMPILED=0)"


@needs_build
def test_the_build_is_current_and_every_listed_module_loads_from_it() -> None:
    code = (
        "import importlib, json, rda_base.compiled as c\n"
        "files = {m: importlib.import_module(m).__file__ for m in c.MODULES}\n"
        "print(json.dumps([c.STATUS, files]))\n"
    )
    status, files = json.loads(fresh(code))
    assert status == "compiled"
    assert sorted(files) == sorted(MODULES)
    for module, path in files.items():
        assert path.startswith(str(BUILD_DIR)) and path.endswith(".so"), module


ANSWERS = """
import hashlib, json, rda_base.compiled as c
from rda.bench import lockstep_without_bus
answers = hashlib.sha256()
_, n, gateway = lockstep_without_bus(1500, lambda msg: answers.update(bytes(msg.data)))
print(json.dumps([c.STATUS, n, answers.hexdigest(), gateway.law.__class__.__module__]))
"""


@needs_build
def test_the_compiled_nodes_answer_fig10_bit_for_bit_as_the_sources() -> None:
    """Both nodes and the gateway's whole cycle: 1500 periods of fig10 in lock step, every
    answer's bytes (correction, status, E2E and MAC) hashed."""
    built = json.loads(fresh(ANSWERS))
    source = json.loads(fresh(ANSWERS, compiled_env="0"))
    assert built[0] == "compiled" and source[0].startswith("off")
    assert built[1] == source[1] == 1500
    assert built[2] == source[2]


PICKLES = """
import copy, json, pickle, rda_base.compiled as c
from dbc.frames import CameraLane, GatewayCorrection
from gateway.modes import DEFAULT_MODE_CONFIG
from vehicle_sim.sensors import DEFAULT_CHAIN
from vehicle_sim.actuator import ActuatorConfig
import gateway.modes
values = [CameraLane(1.25, 45.0), GatewayCorrection(0.01, True, 3), DEFAULT_MODE_CONFIG,
          DEFAULT_CHAIN, ActuatorConfig(latency_periods=2)]
same = [pickle.loads(pickle.dumps(v)) == v and copy.deepcopy(v) == v and copy.copy(v) == v
        for v in values]
print(json.dumps([c.STATUS, gateway.modes.__file__, same]))
"""


@needs_build
def test_compiled_frozen_dataclasses_pickle_and_copy() -> None:
    """Campaigns and Dask pickle sensor chains and configurations."""
    status, path, same = json.loads(fresh(PICKLES))
    assert status == "compiled" and path.endswith(".so")
    assert same == [True] * 5


def test_rda_help_names_the_switch() -> None:
    from tests.cli_util import rda

    out = rda("--help", timeout=120)
    assert out.returncode == 0, out.stderr
    text = " ".join(out.stdout.split())
    assert "RDA_COMPILED=0 runs the node modules from their sources" in text
    assert "make compiled" in text
