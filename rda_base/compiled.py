"""The nodes' hot modules as mypyc extension modules, used only when built from these sources.

``make compiled`` (``python -m tools.compile``) compiles :data:`MODULES` with mypyc, which
ships with mypy, into ``build/mypyc/`` beside the checkout, and writes ``manifest.json``
there: the interpreter the extensions are for, and the SHA-256 of every source they were
compiled from. A wheel (``pip install .``, ``setup.py``) carries the same build in
``rda_base/mypyc/``, used where there is no checkout's build (:func:`default_build_dir`).
The sources stay the one implementation; the extensions are a faster way to run them (the
gateway's cycle about twice as fast; the README's Performance has the figures).

:func:`install` runs in the ``__init__`` of :mod:`dbc`, :mod:`gateway`, :mod:`vehicle_sim`
and :mod:`timing`, before any of their modules is imported. It puts a finder first on
:data:`sys.meta_path` that loads each listed module from its extension, but only when all of
these hold; otherwise nothing changes and every module runs from its source:

* ``RDA_COMPILED`` is not ``0``;
* the manifest exists and was written for this interpreter (its cache tag and platform);
* every listed source has the hash it was compiled from. The modules of one build call each
  other directly, so one edited source disables them all: a stale build never runs.

:data:`STATUS` says which it was and why (``rda bench`` reports it). ``RDA_COMPILED=1`` asks
for the build: a missing or stale one then gives a :class:`CompiledBuildWarning`.
"""

from __future__ import annotations

import copyreg
import dataclasses
import hashlib
import importlib.machinery
import importlib.util
import json
import os
import sys
import sysconfig
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any, Final

__all__ = [
    "BUILD_DIR",
    "ENV",
    "MODULES",
    "PACKAGED_DIR",
    "PACKAGED_DIR_NAME",
    "ROOT",
    "STATUS",
    "CompiledBuildWarning",
    "check_build",
    "default_build_dir",
    "install",
    "interpreter_tag",
    "source_hashes",
]

#: the node modules mypyc compiles: the codec and E2E, SecOC, the rate keeper; the gateway's
#: input path, ECU, modes, limits, node, control law and controller bank; the car's node,
#: simulator, plants, actuator, driver and sensor chain. Not the node base (mypyc refuses the
#: car node's override of its ``bus`` property). Campaigns pickle the sensor chain's and the
#: driver's frozen dataclasses: see :class:`_ExtensionFinder`.
MODULES: Final = (
    "dbc.codec", "dbc.frames", "dbc.lockstep", "dbc.e2e", "dbc.e2e_state", "dbc.secoc",
    "timing.ratekeeper",
    "gateway.inputs", "gateway.plausibility", "gateway.stuck_camera", "gateway.modes",
    "gateway.ecu", "gateway.limits", "gateway.node", "gateway.deadlines",
    "vehicle_sim.node", "vehicle_sim.publisher", "vehicle_sim.simulator",
    "vehicle_sim.actuator", "vehicle_sim.driver", "vehicle_sim.sensors",
    "gateway.control_law", "gateway.law_ops", "gateway.controller", "vehicle_sim.plant",
)  # fmt: skip

ROOT: Final = Path(__file__).resolve().parents[1]  #: the checkout the sources are in
BUILD_DIR: Final = ROOT / "build" / "mypyc"
#: where a wheel carries its build (``setup.py``), inside this package of an installed copy
PACKAGED_DIR_NAME: Final = "mypyc"
PACKAGED_DIR: Final = Path(__file__).resolve().parent / PACKAGED_DIR_NAME
ENV: Final = "RDA_COMPILED"
MANIFEST: Final = "manifest.json"

#: what :func:`install` found: ``"compiled"``, or why the sources run instead
STATUS: str = "not checked"


class CompiledBuildWarning(UserWarning):
    """``RDA_COMPILED=1`` asked for the compiled modules, and they cannot be used."""


def interpreter_tag() -> str:
    """The interpreter an extension module is built for: its cache tag and platform."""
    return f"{sys.implementation.cache_tag}-{sysconfig.get_platform()}"


def source_path(module: str, root: Path = ROOT) -> Path:
    return root.joinpath(*module.split(".")).with_suffix(".py")


def source_hashes(modules: Sequence[str] = MODULES, root: Path = ROOT) -> dict[str, str]:
    """SHA-256 of each module's source under ``root``."""
    return {m: hashlib.sha256(source_path(m, root).read_bytes()).hexdigest() for m in modules}


def _reduce_dataclass(obj: Any) -> tuple[type, tuple[Any, ...]]:
    """Pickle and copy a compiled frozen dataclass through its constructor."""
    return type(obj), tuple(getattr(obj, f.name) for f in dataclasses.fields(obj))


def _picklable(module: ModuleType) -> None:
    """Let ``module``'s frozen dataclasses be pickled and copied (see :class:`_ExtensionFinder`)."""
    for value in vars(module).values():
        params = getattr(value, "__dataclass_params__", None)
        if (
            isinstance(value, type)
            and value.__module__ == module.__name__
            and params is not None
            and params.frozen
            and all(f.init for f in dataclasses.fields(value))
        ):
            copyreg.pickle(value, _reduce_dataclass)


class _ExtensionFinder:  # a meta path finder (importlib.abc would import ~9 ms more)
    """Finds the listed modules (and the build's shared library) in their extension files.

    A compiled class keeps its fields in slots of its own, so pickle and :mod:`copy` restore
    an instance by setting them one by one, which a frozen dataclass's ``__setattr__``
    refuses. Its constructor takes them all, so :func:`copyreg.pickle` sends them through it
    instead. A compiled module loads the compiled modules it imports itself, past this
    finder, so after each module it loads, the finder does that for every compiled module
    loaded so far.
    """

    def __init__(self, files: Mapping[str, Path]) -> None:
        self.files = dict(files)
        self._done: set[str] = set()

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None,
        target: ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        file = self.files.get(fullname)
        if file is None:
            return None
        loader = _ExtensionLoader(fullname, str(file), self)
        return importlib.util.spec_from_file_location(fullname, file, loader=loader)

    def loaded(self) -> None:
        for name in self.files.keys() - self._done:
            module = sys.modules.get(name)
            if module is not None:
                _picklable(module)
                self._done.add(name)


class _ExtensionLoader(importlib.machinery.ExtensionFileLoader):
    def __init__(self, fullname: str, path: str, finder: _ExtensionFinder) -> None:
        super().__init__(fullname, path)
        self.finder = finder

    def exec_module(self, module: ModuleType) -> None:
        super().exec_module(module)
        self.finder.loaded()


def check_build(build_dir: Path, root: Path) -> tuple[str, dict[str, Path]]:
    """The build in ``build_dir`` against the sources under ``root``: ``("compiled", the
    extension file of each module)`` if it can be used, else ``(why not, {})``."""
    manifest_path = build_dir / MANIFEST
    if not manifest_path.is_file():
        if (root / "Makefile").is_file():  # a checkout
            return "not built (make compiled)", {}
        return (
            "not built (a wheel of the sources: built without a C compiler or Python.h, "
            "or with RDA_COMPILED=0)",
            {},
        )
    try:
        manifest = json.loads(manifest_path.read_text())
        built: dict[str, str] = manifest["sources"]
        files = {name: build_dir / rel for name, rel in manifest["files"].items()}
        tag = manifest["interpreter"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"unreadable manifest {manifest_path}: {exc}", {}
    if tag != interpreter_tag():
        return f"built for {tag}, not this interpreter ({interpreter_tag()})", {}
    try:
        now = source_hashes(sorted(built), root)
    except OSError as exc:
        return f"a compiled module's source is missing: {exc}", {}
    changed = sorted(m for m in built if now[m] != built[m])
    if changed:
        return f"stale: {', '.join(changed)} changed since the build (make compiled)", {}
    missing = sorted(str(f) for f in files.values() if not f.is_file())
    if missing:
        return f"incomplete build: {missing[0]} is missing", {}
    return "compiled", files


def default_build_dir() -> Path:
    """The checkout's ``build/mypyc/``, or, where there is none, the build an installed
    wheel carries (``rda_base/mypyc/``)."""
    if not (BUILD_DIR / MANIFEST).is_file() and (PACKAGED_DIR / MANIFEST).is_file():
        return PACKAGED_DIR
    return BUILD_DIR


def install(build_dir: Path | None = None, root: Path = ROOT) -> str:
    """Load the listed modules from a build of exactly their sources, if there is one
    (in ``build_dir``; by default :func:`default_build_dir`).

    Idempotent: the first call decides for the whole process. Returns :data:`STATUS`.
    """
    global STATUS
    if STATUS != "not checked":
        return STATUS
    if build_dir is None:
        build_dir = default_build_dir()
    wanted = os.environ.get(ENV, "")
    if wanted == "0":
        STATUS = f"off ({ENV}=0)"
        return STATUS
    status, files = check_build(build_dir, root)
    if files:
        sys.meta_path.insert(0, _ExtensionFinder(files))
    elif wanted == "1":
        warnings.warn(
            f"{ENV}=1 but the compiled modules cannot be used: {status}; running the sources",
            CompiledBuildWarning,
            stacklevel=2,
        )
    STATUS = status
    return STATUS
