"""The wheel carries the nodes' hot modules compiled with mypyc, when they can be built here.

Everything else about the package is in ``pyproject.toml``. ``build_py`` runs as usual, then
compiles :data:`rda_base.compiled.MODULES` with ``tools.compile`` (the same build as
``make compiled``) into the wheel's ``rda_base/mypyc/``, where an installed copy's
``rda_base.compiled.install`` finds it. It needs a C compiler and Python's headers; without
them, or with ``RDA_COMPILED=0`` set for the build, the wheel holds the sources alone (they
run as they do in a checkout without ``make compiled``), and the build says why. An
editable install (``make setup``) compiles nothing here: ``make compiled`` builds into the
checkout's ``build/mypyc/``.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from typing import Any

from setuptools import Distribution, setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


class BuildPyCompiled(build_py):  # type: ignore[misc]  # setuptools ships no types here
    def run(self) -> None:
        super().run()
        sys.path.insert(0, str(HERE))
        try:
            from rda_base.compiled import PACKAGED_DIR_NAME

            out = Path(self.build_lib) / "rda_base" / PACKAGED_DIR_NAME
            shutil.rmtree(out, ignore_errors=True)  # never a build left from an earlier wheel
            if getattr(self, "editable_mode", False) or os.environ.get("RDA_COMPILED") == "0":
                return
            from tools.compile import build, compiler_missing

            why = compiler_missing()
            if why:
                raise SystemExit(why)
            build(out)
        except (Exception, SystemExit) as exc:  # never fatal: the sources run instead
            print(f"warning: node modules not compiled ({exc}); the sources will run",
                  file=sys.stderr)  # fmt: skip
        finally:
            sys.path.remove(str(HERE))


class PlatformDistribution(Distribution):  # type: ignore[misc]
    """A wheel that will hold extension modules is tagged for this interpreter and platform;
    one that cannot (``RDA_COMPILED=0``, no C compiler or ``Python.h`` here) is pure
    (``py3-none-any``). The tag is chosen before ``build_py`` runs: a compile that fails
    later, for another reason, leaves a platform-tagged wheel of sources."""

    def has_ext_modules(self) -> bool:
        if os.environ.get("RDA_COMPILED") == "0":
            return False
        sys.path.insert(0, str(HERE))
        try:
            from tools.compile import compiler_missing

            return compiler_missing() is None
        finally:
            sys.path.remove(str(HERE))


options: dict[str, Any] = {"cmdclass": {"build_py": BuildPyCompiled}}
setup(distclass=PlatformDistribution, **options)
