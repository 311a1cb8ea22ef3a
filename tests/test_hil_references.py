"""The HIL tier's offline references (tests/hil/references.py): computed on the host, used in
the guest only for the same code. These run without vcan0."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.bus_scenarios import reference_with_can_quantisation
from tests.hil import references


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("refs")
    references.write(out, scenarios=("fig9",))
    return out


def test_a_written_reference_loads_as_the_offline_loop_bit_for_bit(written: Path) -> None:
    loaded, note = references.load(written)
    assert list(loaded) == ["fig9"] and "computed on the host, same code" in note
    trace = reference_with_can_quantisation("fig9", "proposed").trace
    np.testing.assert_array_equal(loaded["fig9"].correction_rad, trace.delta_correction_rad)
    np.testing.assert_array_equal(loaded["fig9"].active, trace.extra["correction_active"] == 1)
    assert loaded["fig9"].active.dtype == bool and 0 < loaded["fig9"].active.sum() < 1500


@pytest.mark.parametrize(
    "changed", ["gateway/control_law.py", "dbc/rda.dbc", "tests/hil/references.py"]
)
def test_a_reference_is_refused_for_other_code(
    written: Path, tmp_path: Path, changed: str
) -> None:
    """A checkout where one file the loop depends on differs (the law, the DBC, the writer
    itself) does not use the file: its tests compute the reference themselves."""
    root = tmp_path / "checkout"
    for name in references.stored_files(written):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(references.ROOT / name, root / name)
    loaded, _ = references.load(written, root)
    assert list(loaded) == ["fig9"]  # the copy is the same code
    with (root / changed).open("ab") as f:
        f.write(b"\n")
    loaded, note = references.load(written, root)
    assert loaded == {} and "is for other code" in note


def test_no_file_or_a_broken_one_means_computing_here(tmp_path: Path) -> None:
    loaded, note = references.load(tmp_path)
    assert loaded == {} and "no " in note
    (tmp_path / references.FILE_NAME).write_bytes(b"not a zip")
    loaded, note = references.load(tmp_path)
    assert loaded == {} and "unreadable" in note


def test_the_fingerprint_lists_the_loop_s_own_modules(written: Path) -> None:
    files = references.stored_files(written)
    for name in ("gateway/control_law.py", "vehicle_sim/plant.py", "dbc/codec.py",
                 "rda/simulation.py", "gateway/data/controller_bank.json"):  # fmt: skip
        assert name in files
