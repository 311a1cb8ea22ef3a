"""``rda simulate`` and ``rda design`` as a user runs them."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from gateway.limits import max_angle_rad
from rda.trace import CSV_COLUMNS
from tests.cli_util import assert_usage_error, rda


def test_list_shows_every_scenario_with_a_description() -> None:
    from vehicle_sim.scenarios import SCENARIOS

    out = rda("simulate", "--list")
    assert out.returncode == 0
    for name, sc in SCENARIOS.items():
        assert name in out.stdout and sc.summary in out.stdout


def test_simulate_writes_csv_summary_and_plot(tmp_path: Path) -> None:
    csv_path, js, png = tmp_path / "r.csv", tmp_path / "s.json", tmp_path / "p.png"
    out = rda(
        "simulate",
        "--scenario",
        "fig10",
        "--method",
        "proposed",
        "--param",
        "Cf=60000",
        "--csv",
        str(csv_path),
        "--summary-json",
        str(js),
        "--plot",
        str(png),
    )
    assert out.returncode == 0, out.stderr
    assert "wall time" in out.stdout
    with csv_path.open() as fh:
        header = next(csv.reader(fh))
    assert tuple(header[: len(CSV_COLUMNS)]) == CSV_COLUMNS
    s = json.loads(js.read_text())
    for key in (
        "departed",
        "max_abs_y_cg_m",
        "max_abs_y_la_m",
        "max_abs_correction_rad",
        "correction_before_first_unsafe_rad",
        "residual_correction_rad",
        "intervention_time_s",
        "y_L_m",
        "road_border_m",
        "wall_time_s",
    ):
        assert key in s
    assert s["params"]["Cf"] == 60000 and s["departed"] is False
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compare_plots_three_methods(tmp_path: Path) -> None:
    """Three methods with the default controller, and proposed with the one it replaced."""
    png, js = tmp_path / "c.png", tmp_path / "c.json"
    out = rda("simulate", "--compare", "fig9", "--plot", str(png), "--summary-json", str(js))
    assert out.returncode == 0, out.stderr
    runs = json.loads(js.read_text())
    assert set(runs) == {"proposed", "direct", "indirect", "proposed, hinf-2026"}
    assert runs["proposed"]["controller"] == "leadlag"
    assert runs["proposed, hinf-2026"]["controller"] == "hinf-2026"
    assert png.stat().st_size > 10_000


def test_compare_with_the_old_controller_at_100_ms(tmp_path: Path) -> None:
    """The issue's picture: the new default beside hinf-2026 with a 100 ms camera."""
    png, js = tmp_path / "c.png", tmp_path / "c.json"
    out = rda(
        "simulate", "--compare", "fig9", "--sensor", "camera_latency_s=0.1",
        "--plot", str(png), "--summary-json", str(js),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    runs = json.loads(js.read_text())
    assert runs["proposed"]["sensors"]["camera_latency_s"] == 0.1
    new, old = runs["proposed"], runs["proposed, hinf-2026"]
    # what the laws ask for; the gateway's limits keep both outputs within the authority
    assert new["max_abs_request_rad"] < 0.1 * old["max_abs_request_rad"]
    authority = max_angle_rad(25.0)
    assert old["max_abs_correction_rad"] <= authority + 1e-12 < old["max_abs_request_rad"]
    out = rda("simulate", "--compare", "fig9", "--compare-with", "none", "--summary-json", str(js))
    assert out.returncode == 0 and set(json.loads(js.read_text())) == {
        "proposed",
        "direct",
        "indirect",
    }


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--scenario", "nope"], ["unknown scenario 'nope'", "fig10"]),
        (["--param", "mass=3"], ["unknown vehicle parameter 'mass'", "Iz"]),
        (["--param", "m=-1300"], ["m=-1300", "expected 0.0 < m"]),
        (["--param", "u=0"], ["u=0", "expected"]),
        (["--param", "Cf"], ["NAME=VALUE"]),
        (["--param", "Cf=soft"], ["expected a number"]),
        (["--profile", "/nonexistent/p.csv"], ["does not exist"]),
        (["--controller", "/nonexistent/k.json"], ["does not exist"]),
        # its trace in memory: 745 GiB was numpy's MemoryError
        (["--duration", "1e6"], ["1e+06 s", "expected at most 10000000"]),
        (["--duration", "1e9"], ["--duration in (0, 1e+07] s, got 1e+09"]),
        # no period to summarise: numpy's "zero-size array" traceback
        (["--duration", "0.005"], ["0.005 s", "shorter than one gateway period", "0.01 s"]),
        (["--duration", "inf"], ["--duration in (0, 1e+07] s", "inf"]),  # an OverflowError
        (["--driver-gain", "1e300"], ["--driver-gain in [0, 10]"]),  # a 300-digit max |y_cg|
        (["--driver-time-scale", "1e-300"], ["--driver-time-scale in [0.1, 10]"]),
        (["--compare", "fig2", "--profile", "/nonexistent/p.csv"], ["--profile and --compare"]),
    ],
)
def test_bad_input_is_one_line_exit_2(args: list[str], needles: list[str]) -> None:
    assert_usage_error(rda("simulate", *args), *needles)


def _packaged_bank() -> dict:
    import json
    from importlib import resources

    text = resources.files("gateway").joinpath("data", "controller_bank.json").read_text()
    return json.loads(text)


def _broken_banks() -> list[tuple[str, object, str]]:
    """Controller files a hand edit or another tool could leave, and what each must say:
    they were tracebacks (AttributeError, a broadcast ValueError, the mode machine's dt
    check), or were taken (a NaN controller that never corrects, reversed bands)."""
    import copy

    bank = _packaged_bank()
    shape, nan, reverse, slow = (copy.deepcopy(bank) for _ in range(4))
    shape["bands"][0]["discrete"]["B"] = [[1.0], [2.0], *bank["bands"][0]["discrete"]["B"]]
    nan["bands"][1]["discrete"]["A"][0][0] = float("nan")
    reverse["bands"].reverse()
    for band in slow["bands"]:
        band["discrete"]["dt"] = 0.02
    return [
        ("null", None, "expected a JSON object, got NoneType"),
        ("list", [], "expected a JSON object, got list"),
        ("no-bands", {**bank, "bands": []}, "a list of at least one band"),
        ("shape", shape, "band 0: expected discrete B of shape (1, 1)"),
        ("nan", nan, "band 1: discrete A holds a value that is not finite"),
        ("reversed", reverse, "expected speed bands in increasing order without overlap"),
        ("slow", slow, "expected a controller with sample time 0.01 s"),
    ]


@pytest.mark.parametrize(("name", "content", "needle"), _broken_banks(), ids=lambda v: str(v))
def test_a_broken_controller_file_is_one_line_for_every_command(
    tmp_path: Path, name: str, content: object, needle: str
) -> None:
    import json

    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(content))
    assert_usage_error(rda("simulate", "--controller", str(path)), needle)
    assert_usage_error(rda("gateway", "--controller", str(path), timeout=60), needle)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("time,angle\n0,0\n1,0\n", "expected a header"),
        ("t_s,delta_driver_rad\n0,0\n1,zero\n", "line 3"),
        ("t_s,delta_driver_rad\n0,0\n", "at least 2 rows"),
        ("t_s,delta_driver_rad\n1,0\n0,0\n", "strictly increasing"),
        ("t_s,delta_driver_rad\n0,0\n1,nan\n", "not finite"),
    ],
)
def test_malformed_profile_csv(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "p.csv"
    f.write_text(text)
    assert_usage_error(rda("simulate", "--profile", str(f)), needle)


def test_profile_csv_drives_the_car(tmp_path: Path) -> None:
    f = tmp_path / "p.csv"
    f.write_text("t_s,delta_driver_deg\n0,0\n1,0.2\n12,0.2\n")
    js = tmp_path / "s.json"
    out = rda("simulate", "--profile", str(f), "--method", "none", "--summary-json", str(js))
    assert out.returncode == 0, out.stderr
    assert json.loads(js.read_text())["departed"] is True


def test_debug_shows_the_traceback() -> None:
    out = rda("--debug", "simulate", "--scenario", "nope")
    assert out.returncode == 2
    assert "Traceback" in out.stderr and "ScenarioError" in out.stderr


@pytest.mark.design
def test_design_json_and_export(tmp_path: Path) -> None:
    pytest.importorskip("slycot")
    exp = tmp_path / "k.json"
    out = rda("design", "--variant", "paper", "--json", "--export", str(exp), "--speed", "30")
    assert out.returncode == 0, out.stderr
    j = json.loads(out.stdout)
    for key in (
        "gamma",
        "robust_stability_peak",
        "controller_order",
        "sample_time_s",
        "stable_at_all_corners",
        "uncertainty_bound_holds",
    ):
        assert key in j
    k = json.loads(exp.read_text())
    assert set(k["discrete"]) == {"A", "B", "C", "D", "dt"}
    # the exported file runs the simulator
    res = rda("simulate", "--scenario", "fig9", "--controller", str(exp))
    assert res.returncode == 0, res.stderr


def test_design_rejects_bad_speed() -> None:
    pytest.importorskip("slycot")
    assert_usage_error(rda("design", "--speed", "80"), "outside Table 1")
