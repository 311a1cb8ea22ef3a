"""Mutation check of the issue-9 building blocks (opendbc's ``safety/tests/mutation.py`` habit):
apply one deliberate bug at a time, run that module's tests, and expect them to fail.

    .venv/bin/python tests/mutation_issue9.py

Not collected by pytest (it runs pytest itself, once per mutant). Exit status 1 if any mutant
survives.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: (file, original text, mutated text, the tests that must catch it); the first occurrence
MUTANTS: list[tuple[str, str, str, str]] = [
    (
        "gateway/limits.py",
        "out = min(max(target, previous_rad - step), previous_rad + step)",
        "out = min(max(target, previous_rad - 2 * step), previous_rad + step)",
        "tests/test_limits.py",
    ),
    (
        "gateway/limits.py",
        "    target = min(max(target, -authority), authority)\n    out =",
        "    out =",
        "tests/test_limits.py",
    ),
    (
        "gateway/limits.py",
        "np.fmin(out, lim.max_speed_mps, out=out)",
        "np.minimum(out, lim.max_speed_mps, out=out)",
        "tests/test_limits.py",
    ),
    (
        "dbc/e2e_state.py",
        "ok >= cfg.min_ok_state_invalid",
        "ok >= cfg.min_ok_state_invalid - 1",
        "tests/test_e2e_state.py",
    ),
    (
        "dbc/e2e_state.py",
        "if new is SMState.INVALID and self.config.clear_to_invalid:",
        "if False:",
        "tests/test_e2e_state.py",
    ),
    (
        "dbc/e2e_state.py",
        "errors <= cfg.max_error_state_valid and",
        "errors <= cfg.max_error_state_valid + 1 and",
        "tests/test_e2e_state.py",
    ),
    (
        "dbc/secoc.py",
        "if not hmac.compare_digest(mac, bytes(frame[AUTHENTIC_LENGTH + 1 :])):",
        "if False:",
        "tests/test_secoc.py",
    ),
    (
        "dbc/secoc.py",
        "if skipped >= self.acceptance_window:",
        "if skipped >= 256:",
        "tests/test_secoc.py",
    ),
    ("dbc/secoc.py", "self.freshness = fv + 1", "self.freshness = fv", "tests/test_secoc.py"),
    (
        "gateway/modes.py",
        "c.valid_cycles >= c.config.arm_cycles and c.state.output_rad == 0.0",
        "c.valid_cycles >= c.config.arm_cycles",
        "tests/test_modes.py",
    ),
    (
        "gateway/modes.py",
        "if target is Mode.ACTIVE and not reset_law:",
        "if target is Mode.ACTIVE:",
        "tests/test_modes.py",
    ),
    (
        "gateway/modes.py",
        "correction = ramp_to_zero(state.output_rad, speed_for_limits, config.dt_s, config.limits)",
        "correction = 0.0",
        "tests/test_modes.py",
    ),
    (
        "gateway/plausibility.py",
        "> config.look_ahead_tolerance_m",
        "> 20.0",
        "tests/test_plausibility.py",
    ),
    (
        "gateway/plausibility.py",
        "+ config.design_look_ahead_m * config.friction_coefficient * GRAVITY_MPS2 / u",
        "+ 0.0",
        "tests/test_plausibility.py",
    ),
]


def main() -> int:
    survivors = 0
    for name, original, mutated, tests in MUTANTS:
        path = ROOT / name
        source = path.read_text()
        if original not in source:
            print(f"STALE    {name}: the original text is gone: {original[:60]!r}")
            survivors += 1
            continue
        path.write_text(source.replace(original, mutated, 1))
        try:
            result = subprocess.run(
                [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", tests],
                cwd=ROOT,
                capture_output=True,
                text=True,
                check=False,
            )
        finally:
            path.write_text(source)
        killed = result.returncode != 0
        survivors += not killed
        print(f"{'killed  ' if killed else 'SURVIVED'} {name}: {mutated.strip()[:70]}")
    print(f"{len(MUTANTS) - survivors} of {len(MUTANTS)} mutants killed")
    return 1 if survivors else 0


if __name__ == "__main__":
    raise SystemExit(main())
