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
