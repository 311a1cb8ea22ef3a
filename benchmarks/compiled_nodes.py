"""What the mypyc build buys: the same figures with the node modules compiled and interpreted.

    make compiled && .venv/bin/python benchmarks/compiled_nodes.py [--rounds 2]

Alternately with the build (``build/mypyc``, :mod:`rda_base.compiled`) and with
``RDA_COMPILED=0``, each time in a fresh interpreter, it times ``rda bench``'s own
measurements: the gateway's cycle (``measure_cycle``), both nodes' work per lock-step period
(``measure_lockstep_floor``) and the control law's step (``measure_law``). It prints both and
their ratios.

So that a speed-up is not bought with different behaviour, each side also runs that fig10
lock step (``rda.bench.lockstep_without_bus``) with the gateway's answers recorded, and the
two must be equal bit for bit (exit status 1 otherwise).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rda_base.compiled import BUILD_DIR, ENV, check_build  # noqa: E402

#: one measurement in a fresh interpreter; prints one JSON line
PROBE = """
import hashlib, json, warnings
warnings.simplefilter("ignore")
import rda_base.compiled
from rda.bench import lockstep_without_bus, measure_cycle, measure_law, measure_lockstep_floor

answers = hashlib.sha256()
lockstep_without_bus(1500, lambda msg: answers.update(bytes(msg.data)))
cycle = measure_cycle(5000)
floor = measure_lockstep_floor(1500, round_trips=10)
law = measure_law(5000, vehicles=1000)
print(json.dumps({
    "status": rda_base.compiled.STATUS,
    "cycle_us_p50": cycle["cycle_us_p50"], "codec_floor_us_p50": cycle["codec_floor_us_p50"],
    "nodes_us_per_period": floor["nodes_us_per_period"], "law_step_us": law["law_step_us"],
    "answers_sha256": answers.hexdigest(),
}))
"""

COLUMNS = ("cycle_us_p50", "codec_floor_us_p50", "nodes_us_per_period", "law_step_us")


def measure(compiled: bool) -> dict[str, float | str]:
    env = {**os.environ, ENV: "1" if compiled else "0"}
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env=env,
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        sys.exit(f"the measurement failed: {last}")
    result: dict[str, float | str] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--rounds", type=int, default=2, help="alternations (default: 2)")
    args = parser.parse_args()
    status = check_build(BUILD_DIR, ROOT)[0]
    if status != "compiled":
        print(f"error: no current build ({status}); run `make compiled` first", file=sys.stderr)
        return 2
    rows: list[tuple[str, dict[str, float | str]]] = []
    for _ in range(args.rounds):
        rows.append(("interpreted", measure(False)))
        rows.append(("compiled", measure(True)))
    print(f"{'modules':12s} {'cycle µs':>9s} {'floor µs':>9s} {'ratio':>6s} {'nodes µs':>9s} "
          f"{'law µs':>7s}")  # fmt: skip
    for name, r in rows:
        assert (r["status"] == "compiled") == (name == "compiled"), f"{name}: {r['status']}"
        cycle, floor = float(r["cycle_us_p50"]), float(r["codec_floor_us_p50"])
        print(f"{name:12s} {cycle:9.1f} {floor:9.1f} {cycle / floor:6.2f} "
              f"{float(r['nodes_us_per_period']):9.1f} {float(r['law_step_us']):7.2f}")  # fmt: skip

    def best(name: str, key: str) -> float:
        return min(float(r[key]) for n, r in rows if n == name)

    parts = []
    for key, label in (("cycle_us_p50", "the cycle"), ("nodes_us_per_period", "both nodes"),
                       ("law_step_us", "the law's step")):  # fmt: skip
        i, c = best("interpreted", key), best("compiled", key)
        parts.append(f"{label} {i:.3g} -> {c:.3g} µs ({i / c:.2f}x)")
    print("best of each: " + ", ".join(parts))
    hashes = {str(r["answers_sha256"]) for _, r in rows}
    if len(hashes) != 1:
        print(f"the gateway's answers differ: {sorted(hashes)}", file=sys.stderr)
        return 1
    print("the gateway's 1500 answers of fig10 are bit for bit the same, compiled and not")
    return 0


if __name__ == "__main__":
    sys.exit(main())
