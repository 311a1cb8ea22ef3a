"""What compiling the nodes' own modules with mypyc would buy: an experiment that prints figures.

    .venv/bin/python benchmarks/compiled_nodes.py [--rounds 2]

The project runs as interpreted Python. This copies the committed tree (``git archive HEAD``)
into a temporary folder and compiles :data:`MODULES` there with mypyc, which ships with mypy
(it needs a C compiler: ``apt-get install gcc``). Then, alternately in the checkout and in
the compiled copy, each time in a fresh interpreter, it times ``rda bench``'s own
measurements: the gateway's cycle (``measure_cycle``) and both nodes' work per lock-step
period (``measure_lockstep_floor``). It prints both and their ratios.

So that a speed-up is not bought with different behaviour, each side also runs that fig10
lock step (``rda.bench.lockstep_without_bus``) with the gateway's answers recorded, and the
two must be equal bit for bit (exit status 1 otherwise).

Nothing in the checkout changes. Why the project does not compile them (yet) is in the
README, Performance.
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the nodes' own pure-Python modules mypyc compiles as they are (``dbc.codec`` and the control
#: law do not: a mypyc internal error, and numpy arrays where the hints say float)
MODULES = (
    "dbc/e2e.py", "dbc/e2e_state.py", "dbc/secoc.py",
    "gateway/inputs.py", "gateway/plausibility.py", "gateway/stuck_camera.py",
    "gateway/modes.py", "gateway/ecu.py", "gateway/limits.py", "gateway/node.py",
    "vehicle_sim/node.py", "vehicle_sim/publisher.py", "vehicle_sim/simulator.py",
    "vehicle_sim/actuator.py", "vehicle_sim/driver.py", "vehicle_sim/sensors.py",
)  # fmt: skip

#: one measurement in a fresh interpreter; prints one JSON line
PROBE = """
import hashlib, json, warnings
warnings.simplefilter("ignore")
import gateway.inputs
from rda.bench import lockstep_without_bus, measure_cycle, measure_lockstep_floor

answers = hashlib.sha256()
lockstep_without_bus(1500, lambda msg: answers.update(bytes(msg.data)))
cycle = measure_cycle(3000)
floor = measure_lockstep_floor(1500, round_trips=10)
print(json.dumps({
    "compiled": gateway.inputs.__file__.endswith(".so"),
    "cycle_us_p50": cycle["cycle_us_p50"], "codec_floor_us_p50": cycle["codec_floor_us_p50"],
    "nodes_us_per_period": floor["nodes_us_per_period"], "answers_sha256": answers.hexdigest(),
}))
"""


def compiled_copy(into: Path) -> Path:
    """The committed tree in ``into``, with :data:`MODULES` compiled next to their sources."""
    archive = subprocess.run(["git", "archive", "HEAD"], cwd=ROOT, capture_output=True,
                             check=True).stdout  # fmt: skip
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    # mypyc builds through setuptools, which would read the project's pyproject.toml
    (into / "pyproject.toml").rename(into / "pyproject.toml.aside")
    modes = into / "gateway" / "modes.py"  # a compiled module's __doc__ is None
    text = modes.read_text()
    guard = "if __doc__ is not None:"
    assert guard in text, "gateway/modes.py changed: update this benchmark's patch"
    modes.write_text(text.replace(guard, "if isinstance(globals().get('__doc__'), str):"))
    mypyc = Path(sys.executable).parent / "mypyc"
    done = subprocess.run([str(mypyc), *MODULES], cwd=into, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"mypyc failed: {(done.stdout + done.stderr).strip().splitlines()[-1:]}")
    return into


def measure(tree: Path) -> dict[str, float | str | bool]:
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=tempfile.gettempdir(),
                          env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"},
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        sys.exit(f"the measurement in {tree} failed: {last}")
    result: dict[str, float | str | bool] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--rounds", type=int, default=2, help="alternations (default: 2)")
    args = parser.parse_args()
    if shutil.which("gcc") is None and shutil.which("cc") is None:
        print("needs a C compiler (apt-get install gcc)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="rda-mypyc-") as tmp:
        copy = compiled_copy(Path(tmp))
        rows: list[tuple[str, dict[str, float | str | bool]]] = []
        for _ in range(args.rounds):
            rows.append(("interpreted", measure(ROOT)))
            rows.append(("compiled", measure(copy)))
    print(f"{'tree':12s} {'cycle µs':>9s} {'floor µs':>9s} {'ratio':>6s} {'nodes µs':>9s}")
    for name, r in rows:
        assert r["compiled"] == (name == "compiled"), f"{name}: the wrong modules were imported"
        cycle, floor = float(r["cycle_us_p50"]), float(r["codec_floor_us_p50"])
        print(f"{name:12s} {cycle:9.1f} {floor:9.1f} {cycle / floor:6.2f} "
              f"{float(r['nodes_us_per_period']):9.1f}")  # fmt: skip
    def best(name: str, key: str) -> float:
        return min(float(r[key]) for n, r in rows if n == name)

    cycle_i, cycle_c = best("interpreted", "cycle_us_p50"), best("compiled", "cycle_us_p50")
    nodes_i = best("interpreted", "nodes_us_per_period")
    nodes_c = best("compiled", "nodes_us_per_period")
    print(f"best of each: the cycle {cycle_i:.1f} -> {cycle_c:.1f} µs ({cycle_i / cycle_c:.2f}x), "
          f"both nodes {nodes_i:.1f} -> {nodes_c:.1f} µs a period ({nodes_i / nodes_c:.2f}x)")
    hashes = {str(r["answers_sha256"]) for _, r in rows}
    if len(hashes) != 1:
        print(f"the gateway's answers differ between the trees: {sorted(hashes)}", file=sys.stderr)
        return 1
    print("the gateway's 1500 answers of fig10 are bit for bit the same in both trees")
    return 0


if __name__ == "__main__":
    sys.exit(main())
