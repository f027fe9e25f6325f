"""Every ```python block of README.md runs as printed (issue 16, item 1).

The blocks run top to bottom, each in a fresh Python process (as a newcomer pastes them into a
script), all in one temporary folder: a block may read a file an earlier block wrote (the
Python API block simulates and writes ``walk.parquet``, later blocks read it), as the README
says. A block preceded by ``<!-- readme-test: compile-only (REASON) -->`` needs something a
test machine does not have (a serial device, the development datasets); it is compiled only.
The child processes share the tests' persistent compilation cache, so a warm run costs mostly
the one short simulated walk and the imports.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
_FENCE = re.compile(r"^```python\s*$")
_MARKER = re.compile(r"^<!--\s*readme-test:\s*compile-only\s*\((?P<why>[^)]+)\)\s*-->\s*$")
# reasons a block may be compile-only; anything else should be made to run
_ALLOWED_REASONS = ("needs ../shared/data", "needs a serial device")


def _blocks(text: str) -> list[tuple[int, str, str | None]]:
    """``(first line number, source, compile-only reason or None)`` of each python block."""
    lines = text.splitlines()
    out = []
    i = 0
    while i < len(lines):
        if _FENCE.match(lines[i]):
            start = i + 1
            j = start
            while not lines[j].startswith("```"):
                j += 1
            prev = next((lines[k] for k in range(i - 1, -1, -1) if lines[k].strip()), "")
            m = _MARKER.match(prev.strip())
            out.append((start + 1, "\n".join(lines[start:j]) + "\n", m["why"] if m else None))
            i = j
        i += 1
    return out


BLOCKS = _blocks(README.read_text())


def test_blocks_compile_and_markers_are_few():
    assert len(BLOCKS) >= 10, "README python blocks not found"
    for line, src, _ in BLOCKS:
        compile(src, f"README.md:{line}", "exec")
    marked = [(line, why) for line, _, why in BLOCKS if why is not None]
    assert len(marked) <= 4, f"too many compile-only README blocks: {marked}"
    for line, why in marked:
        assert why.startswith(_ALLOWED_REASONS), f"README.md:{line}: compile-only because {why!r}"


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    cache = Path(os.environ.get("JAXMOCAP_TEST_CACHE", Path.home() / ".cache" / "jaxmocap-tests"))
    # jax reads its config flags from upper-case environment variables
    env["JAX_COMPILATION_CACHE_DIR"] = str(cache / "jax")
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "-1"
    env["MPLBACKEND"] = "Agg"
    env.pop("JAX_ENABLE_X64", None)  # the blocks say what they need
    return env


@pytest.mark.slow
def test_readme_blocks_run_as_printed(tmp_path):
    pytest.importorskip("jaxmocap.sim")
    env = _child_env()
    failures, timings = [], []
    for line, src, why in BLOCKS:
        if why is not None:
            continue
        script = tmp_path / f"readme_block_{line}.py"
        script.write_text(src)
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, script.name],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        timings.append(f"README.md:{line} {time.perf_counter() - t0:.1f} s")
        if proc.returncode != 0:
            failures.append(f"README.md:{line} exit {proc.returncode}\n{proc.stderr[-3000:]}")
    print("\n".join(timings))
    assert not failures, "\n\n".join(failures)
