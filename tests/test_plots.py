"""The time-series plots: every method its own colour and style, the limits grey."""

from __future__ import annotations

from pathlib import Path

from rda.plots import _SPARE_STYLES, LIMIT_COLOUR, METHOD_STYLES, plot_traces
from rda.simulation import simulate
from vehicle_sim.scenarios import SCENARIOS


def test_every_method_has_its_own_colour_and_style_and_limits_are_grey() -> None:
    styles = [*METHOD_STYLES.values(), *_SPARE_STYLES]
    colours = [c for c, _ in styles]
    assert len(set(colours)) == len(colours)
    assert len({str(ls) for _, ls in METHOD_STYLES.values()}) == len(METHOD_STYLES)
    assert LIMIT_COLOUR not in colours and "tab:orange" not in colours


def test_compare_plot_is_written(tmp_path: Path) -> None:
    runs = {m: simulate(SCENARIOS["fig10"], m, duration_s=2.0).trace for m in METHOD_STYLES}
    path = tmp_path / "p.png"
    plot_traces(runs, path, title="four methods")
    assert path.read_bytes()[:4] == b"\x89PNG"
