"""The offline references of the HIL runs, computable on the host before the VM boots.

A lock-step run on ``vcan0`` must give, bit for bit, the corrections of the offline loop with
the CAN quantisation (:func:`tests.bus_scenarios.reference_with_can_quantisation`). That loop
needs no bus, and under the guest's software emulation it costs ~14 s a scenario (0.3 s on
the host), once per pytest worker that needs it. So ``rda hil`` computes them on the host
first (``python -m tests.hil.references OUT``), into ``OUT/references.npz``, and the guest's
tests load them from there.

The comparison then also says more: the nodes running in the guest, on another (emulated)
CPU, reproduce the loop computed on the host.

A file is only used for the code it was computed from. It holds a fingerprint: a SHA-256 of
the Python and numpy versions and of every project source file the computation imported
(and the DBC and the controller bank), listed in the file. The guest recomputes that hash
from its own checkout; if anything differs, or the file is absent, the reference is computed
where the test runs, as before, and the test says so.
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rda_base import compiled

__all__ = ["FILE_NAME", "SCENARIOS", "Reference", "compute", "load", "stored_files", "write"]

FILE_NAME = "references.npz"
#: the scenarios the tier compares bit for bit (tests/hil/test_hil_nodes.py), method proposed
SCENARIOS = ("fig10", "fig9")
METHOD = "proposed"
ROOT = Path(__file__).resolve().parents[2]
#: always in the fingerprint: the packaged data the loop reads (the wire contract and the
#: controller bank), and this file (run as ``__main__``, so not found among the modules)
_ALWAYS = ("dbc/rda.dbc", "gateway/data/controller_bank.json", "tests/hil/references.py")
_PACKAGES = (
    "busnode", "dbc", "gateway", "rda", "rda_base", "tests", "timing", "vehicle_model",
    "vehicle_sim",
)  # fmt: skip


@dataclass(frozen=True)
class Reference:
    """One scenario's offline loop with the CAN quantisation, per gateway cycle."""

    correction_rad: NDArray[np.float64]
    active: NDArray[np.bool_]  #: GWC_Active: off while the gateway arms (INIT, STANDBY)


def compute(scenario: str) -> Reference:
    from tests.bus_scenarios import reference_with_can_quantisation

    trace = reference_with_can_quantisation(scenario, METHOD).trace
    return Reference(trace.delta_correction_rad, trace.extra["correction_active"] == 1.0)


def _project_sources(root: Path) -> list[str]:
    """The project's source files imported in this process, relative to ``root``."""
    files = set(_ALWAYS)
    for module in list(sys.modules.values()):
        path = getattr(module, "__file__", None)
        if not path or module.__name__.split(".")[0] not in _PACKAGES:
            continue
        if module.__name__ in compiled.MODULES:  # the source, whether it runs compiled or not
            path = str(compiled.source_path(module.__name__))
        try:
            files.add(Path(path).resolve().relative_to(root).as_posix())
        except ValueError:  # a package of the same name from elsewhere
            continue
    return sorted(files)


def fingerprint(root: Path, files: Sequence[str]) -> str:
    digest = hashlib.sha256()
    digest.update(f"python {sys.version}\nnumpy {np.__version__}\n".encode())
    for name in files:
        digest.update(f"{name}\n".encode())
        digest.update((root / name).read_bytes())
    return digest.hexdigest()


def write(out: Path, root: Path = ROOT, scenarios: Sequence[str] = SCENARIOS) -> Path:
    """Compute every scenario's reference here and save them, fingerprinted, to ``out``."""
    references = {scenario: compute(scenario) for scenario in scenarios}
    files = _project_sources(root)
    arrays: dict[str, NDArray[np.generic]] = {}
    for scenario, ref in references.items():
        arrays[f"{scenario}/correction_rad"] = ref.correction_rad
        arrays[f"{scenario}/active"] = ref.active
    meta = {"files": files, "fingerprint": fingerprint(root, files)}
    path = out / FILE_NAME
    out.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)  # type: ignore[arg-type]
    return path


def stored_files(out: Path) -> list[str]:
    """The files whose contents the fingerprint in ``out`` covers."""
    with np.load(out / FILE_NAME) as data:
        files: list[str] = json.loads(str(data["meta"]))["files"]
    return files


def load(out: Path, root: Path = ROOT) -> tuple[dict[str, Reference], str]:
    """The references saved in ``out``, if they were computed from this checkout's code, and
    a one-line account of why they are (or are not) used."""
    path = out / FILE_NAME
    if not path.is_file():
        return {}, f"no {path}: computing each reference here"
    try:
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            stored = {name: data[name] for name in data.files if name != "meta"}
        current = fingerprint(root, meta["files"])
    except (OSError, ValueError, KeyError) as exc:
        return {}, f"{path} unreadable ({exc}): computing each reference here"
    if current != meta["fingerprint"]:
        return {}, f"{path} is for other code: computing each reference here"
    scenarios = sorted({name.split("/")[0] for name in stored})
    references = {
        s: Reference(stored[f"{s}/correction_rad"], stored[f"{s}/active"].astype(bool))
        for s in scenarios
    }
    return references, f"{', '.join(scenarios)} from {path} (computed on the host, same code)"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1 or args[0].startswith("-"):
        print("usage: python -m tests.hil.references OUT_FOLDER", file=sys.stderr)
        return 2
    print(write(Path(args[0])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
