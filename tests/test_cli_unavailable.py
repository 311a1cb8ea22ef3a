"""The top-level ``rda`` command: a subcommand whose module cannot load says why, in one line,
with exit status 2, whatever arguments it was given, and the other subcommands keep working;
``--version`` says the installed version."""

from __future__ import annotations

import importlib
from types import ModuleType

import pytest

from rda import cli


def test_an_unloadable_subcommand_says_why(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real = importlib.import_module

    def import_module(name: str, package: str | None = None) -> ModuleType:
        if name == "rda.commands.design":
            raise ImportError("No module named 'slycot'")
        return real(name, package)

    monkeypatch.setattr(cli.importlib, "import_module", import_module)
    assert cli.main(["design", "--json", "--variant", "paper"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err == ["rda design: unavailable: No module named 'slycot'"]
    assert cli.main(["simulate", "--list"]) == 0


def test_version_is_the_installed_distribution_s(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib import metadata

    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"rda {metadata.version('rda-gateway')}"


def test_ctrl_c_while_the_cli_itself_loads_is_130_and_no_traceback() -> None:
    """The console script imports ``rda.cli`` (~40 ms) before anything can catch Ctrl-C, and
    a Ctrl-C then was a traceback. Its entry (``rda.entry``) now catches it. The Ctrl-C is
    made to land there by a finder that raises it when ``rda.cli`` is looked up."""
    import subprocess
    import sys

    probe = (
        "import sys\n"
        "class Interrupt:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'rda.cli':\n"
        "            raise KeyboardInterrupt\n"
        "sys.meta_path.insert(0, Interrupt())\n"
        "from rda.entry import main\n"
        "sys.exit(main())\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert out.returncode == 130 and "Traceback" not in out.stderr, out.stderr


def test_the_console_script_is_the_entry_that_catches_it() -> None:
    from importlib.metadata import entry_points

    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "rda"]
    assert script.value == "rda.entry:main"
