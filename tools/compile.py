"""Compile the nodes' hot modules with mypyc into ``build/mypyc/`` (``make compiled``).

    .venv/bin/python -m tools.compile [--out DIR]

mypyc ships with mypy (the dev extra) and needs a C compiler and Python's headers (the
Makefile installs ``gcc`` and ``python3-dev`` with apt-get when they are missing). It
compiles :data:`rda_base.compiled.MODULES` from a copy of the node packages, so that nothing
is written into the checkout but the build folder, and writes the manifest that
:func:`rda_base.compiled.install` checks before it loads a single extension: the interpreter,
the source hashes (taken of the very files that were compiled) and each module's file. The
new build replaces the old one only once it is complete.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

from rda_base.compiled import BUILD_DIR, MANIFEST, MODULES, ROOT, interpreter_tag, source_hashes

#: the packages mypyc reads: the compiled modules and everything they import of the project
PACKAGES = ("rda_base", "dbc", "busnode", "timing", "vehicle_model", "gateway", "vehicle_sim")

SETUP = """
import sys
from setuptools import setup
from mypyc.build import mypycify
modules = sys.argv[1].split(",")
setup(
    name="rda-compiled",
    ext_modules=mypycify([m.replace(".", "/") + ".py" for m in modules], opt_level="3"),
    script_args=["build_ext", "--build-lib", sys.argv[2], "--build-temp", sys.argv[3]],
)
"""


def compiler_missing() -> str | None:
    """Why mypyc cannot build here (no C compiler, or no ``Python.h``), or None."""
    if shutil.which("gcc") is None and shutil.which("cc") is None:
        return "mypyc needs a C compiler: apt-get install gcc python3-dev"
    if not (Path(sysconfig.get_path("include")) / "Python.h").is_file():
        return "mypyc needs Python's headers (Python.h): apt-get install python3-dev"
    return None


def build(out: Path = BUILD_DIR) -> dict[str, object]:
    """Compile into ``out`` (replaced whole); returns the manifest."""
    with tempfile.TemporaryDirectory(prefix="rda-mypyc-") as tmp:
        src = Path(tmp) / "src"
        for package in PACKAGES:
            shutil.copytree(
                ROOT / package, src / package, ignore=shutil.ignore_patterns("__pycache__")
            )
        hashes = source_hashes(MODULES, src)  # of the copies mypyc compiles
        lib = Path(tmp) / "lib"
        done = subprocess.run(
            [sys.executable, "-c", SETUP, ",".join(MODULES), str(lib), str(Path(tmp) / "t")],
            cwd=src,
            capture_output=True,
            text=True,
        )
        if done.returncode != 0:
            tail = (done.stdout + done.stderr).strip().splitlines()[-5:]
            raise SystemExit(
                "mypyc failed; the node modules will run from their sources:\n  "
                + "\n  ".join(tail)
            )
        files: dict[str, str] = {}
        for so in sorted(lib.rglob("*.so")):
            rel = so.relative_to(lib)
            name = ".".join((*rel.parent.parts, rel.name.split(".")[0]))
            files[name] = str(rel)
        missing = sorted(set(MODULES) - set(files))
        if missing:
            raise SystemExit(f"mypyc built no extension for {', '.join(missing)}")
        manifest: dict[str, object] = {
            "interpreter": interpreter_tag(),
            "sources": hashes,
            "files": files,
            "built": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        (lib / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        out.parent.mkdir(parents=True, exist_ok=True)
        staged = out.with_name(out.name + ".new")
        shutil.rmtree(staged, ignore_errors=True)
        shutil.copytree(lib, staged)
        shutil.rmtree(out, ignore_errors=True)
        staged.rename(out)
    return manifest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.compile",
        description="Compile the nodes' hot modules with mypyc into build/mypyc/ "
        "(used automatically while their sources are unchanged; RDA_COMPILED=0 turns it off).",
    )
    parser.add_argument("--out", type=Path, default=BUILD_DIR, help=f"default: {BUILD_DIR}")
    args = parser.parse_args(argv)
    why = compiler_missing()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    build(args.out)
    print(f"compiled {len(MODULES)} modules into {args.out} in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
