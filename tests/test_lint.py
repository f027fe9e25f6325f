"""The repository passes its linter, formatter and (optionally) type checker.

- ``ruff check`` and ``ruff format --check`` run over the whole repository (jaxmocap, tests,
  benchmarks) with the configuration in ``pyproject.toml``; each is skipped cleanly when ruff
  is not installed in the interpreter running the tests (``sys.executable -m ruff``).
- ``pyright`` runs on ``jaxmocap/`` only when the environment variable
  ``JAXMOCAP_TEST_PYRIGHT=1`` is set, because it needs node and takes one to two minutes;
  it is skipped cleanly when the variable is unset or pyright is not installed. Run it with
  ``JAXMOCAP_TEST_PYRIGHT=1 .venv/bin/python -m pytest -q tests/test_lint.py``.

On failure the tool's own report is shown, so the message names file, line and rule.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd: list[str], timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, check=False
    )


def _ruff() -> list[str]:
    if importlib.util.find_spec("ruff") is None:
        pytest.skip("ruff is not installed in this interpreter (pip install ruff)")
    return [sys.executable, "-m", "ruff"]


def _report(proc: subprocess.CompletedProcess[str]) -> str:
    return f"exit status {proc.returncode}\n{proc.stdout}\n{proc.stderr}"


def test_ruff_check():
    proc = _run([*_ruff(), "check", "--no-cache", "--output-format=concise", "."], 60)
    assert proc.returncode == 0, _report(proc)


def test_ruff_format():
    proc = _run([*_ruff(), "format", "--no-cache", "--check", "."], 60)
    assert proc.returncode == 0, _report(proc)


def _pyright() -> list[str]:
    if os.environ.get("JAXMOCAP_TEST_PYRIGHT") != "1":
        pytest.skip("set JAXMOCAP_TEST_PYRIGHT=1 to run pyright (needs node, slow)")
    here = Path(sys.executable).parent / "pyright"
    exe = str(here) if here.exists() else shutil.which("pyright")
    if exe is None:
        pytest.skip("pyright is not installed (pip install pyright)")
    return [exe, "--pythonpath", sys.executable]


def test_pyright():
    proc = _run([*_pyright(), "jaxmocap"], 600)
    assert proc.returncode == 0, _report(proc)
    assert re.search(r"^0 errors\b", proc.stdout, re.MULTILINE), _report(proc)


def test_ruff_catches_a_violation(tmp_path):
    """The check above is live: the same configuration rejects an unused import."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n")
    proc = _run(
        [*_ruff(), "check", "--no-cache", "--config", str(ROOT / "pyproject.toml"), str(bad)],
        60,
    )
    assert proc.returncode == 1, _report(proc)
    assert "F401" in proc.stdout, _report(proc)
