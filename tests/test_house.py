"""The house: the contract imports without numba, the rooms import only what the contracts allow
(lint-imports, with no exemption), `tirl reproduce` never loads the dashboard, and the one progress
line.

No test counts a module's lines: a module is one idea, and length is a smell to look at, never a
limit to squeeze under (a 500-line cap once packed files instead of shaping them)."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import tomllib

import pytest

from tirl_core.experiments.progress import ProgressBar

REPO = Path(__file__).resolve().parents[1]


def loaded_after(code: str) -> set[str]:
    """Top-level module names loaded by a fresh interpreter after running ``code``."""
    out = subprocess.run([sys.executable, "-c", f"{code}\nimport sys\nprint(' '.join(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True, cwd=REPO)
    return {m.split(".")[0] for m in out.stdout.split()}


@pytest.mark.parametrize("module", ["tirl_core.spec.records", "tirl_core", "tirl_core.spec.config", "tirl_logging",
                                    "tirl_report.claims"])
def test_the_contract_and_the_readers_import_without_numba(module):
    assert "numba" not in loaded_after(f"import {module}")


def test_the_engine_still_loads_numba_when_used():
    assert "numba" in loaded_after("import tirl_core; tirl_core.run")


def test_reproduce_and_the_report_never_load_the_dashboard():
    loaded = loaded_after("import tirl.cli, tirl_report.build, tirl_core.experiments.reproduce")
    assert "dashboard" not in loaded and "streamlit" not in loaded


def test_import_contracts_hold():
    """The same check `make test` runs first: the rooms' import contracts in pyproject.toml."""
    out = subprocess.run([str(Path(sys.executable).with_name("lint-imports")), "--no-cache"], capture_output=True,
                         text=True, cwd=REPO)
    assert out.returncode == 0, out.stdout[-3000:]
    assert "0 broken" in out.stdout


def test_no_contract_has_an_exemption():
    """A contract with ignore_imports is a drawing with exceptions; the house has none."""
    contracts = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    assert len(contracts) >= 9
    assert [c["name"] for c in contracts if c.get("ignore_imports")] == []


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_one_progress_line_for_runs_and_sweeps():
    term = Terminal()
    bar = ProgressBar(10, "sweep", "runs", stream=term, eta=True, min_interval=0.0)
    bar.update(2, "(2 already complete)  failures 0")
    bar.update(6, "(2 already complete)  failures 1")
    bar.close()
    lines = term.getvalue().split("\r")
    assert lines[-1].startswith("sweep [#########") and " 6/10 runs  (2 already complete)  failures 1" in lines[-1]
    assert "ETA" in lines[-1] and term.getvalue().endswith("\n")
    piped = io.StringIO()                           # not a terminal: nothing is drawn
    quiet = ProgressBar(3, "exp3", "episodes", stream=piped)
    quiet.update(1, "steps 10  streak 0")
    quiet.close()
    assert piped.getvalue() == ""
