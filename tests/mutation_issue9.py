"""Mutation check of the issue-9 building blocks (opendbc's ``safety/tests/mutation.py`` habit):
apply one deliberate bug at a time, run that module's tests, and expect them to fail.

    .venv/bin/python tests/mutation_issue9.py

Not collected by pytest (it runs pytest itself, once per mutant). Exit status 1 if any mutant
survives.
"""

from __future__ import annotations

from mutation_run import run_mutants  # run as a script: tests/ is on sys.path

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
        "correction = ramp_to_zero(previous, speed_for_limits, config.dt_s, config.limits)",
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
    return run_mutants(MUTANTS)


if __name__ == "__main__":
    raise SystemExit(main())
