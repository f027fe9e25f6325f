"""Every ```python block of README.md and of the documentation pages runs as printed.

The blocks run top to bottom, each in a fresh Python process (as a newcomer pastes them into a
script), all in one temporary folder: README.md first, then the pages of ``jaxmocap/docs/`` in
the order of its ``mkdocs.yml`` nav. A block may read a file an earlier block wrote (the
README's Python API tour simulates and writes ``walk.parquet``, the pages' blocks read it), as
the pages say. A block preceded by ``<!-- docs-test: compile-only (REASON) -->`` (or the older
``readme-test:``) needs something a test machine does not have (a serial device, the
development datasets); it is compiled only. The child processes share the tests' persistent
compilation cache, so a warm run costs mostly the one short simulated walk and the imports.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS_CONFIG = ROOT / "jaxmocap" / "docs" / "mkdocs.yml"
PAGES = DOCS_CONFIG.parent / "pages"
_FENCE = re.compile(r"^```python\s*$")
_MARKER = re.compile(r"^<!--\s*(?:docs|readme)-test:\s*compile-only\s*\((?P<why>[^)]+)\)\s*-->\s*$")
_NAV_PAGE = re.compile(r"^\s*-\s*(?:[^:]+:\s*)?(?P<page>[\w./-]+\.md)\s*$")
# reasons a block may be compile-only; anything else should be made to run
_ALLOWED_REASONS = ("needs ../shared/data", "needs a serial device")
MAX_COMPILE_ONLY = 4


def nav_pages(config: Path = DOCS_CONFIG) -> list[Path]:
    """The pages of the docs' ``nav``, in its order (read without YAML: one page a line)."""
    return [
        PAGES / m["page"]
        for line in config.read_text().splitlines()
        if (m := _NAV_PAGE.match(line))
    ]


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


DOCUMENTS = [README, *nav_pages()]
# (where, e.g. "README.md:160" or "jaxmocap/docs/pages/orientation.md:40", source, reason)
BLOCKS = [
    (f"{doc.relative_to(ROOT)}:{line}", src, why)
    for doc in DOCUMENTS
    for line, src, why in _blocks(doc.read_text())
]


def test_blocks_compile_and_markers_are_few():
    assert len(BLOCKS) >= 10, "python blocks of README.md and the docs pages not found"
    assert any(where.startswith("README.md:") for where, _, _ in BLOCKS), "README has no block"
    for where, src, _ in BLOCKS:
        compile(src, where, "exec")
    marked = [(where, why) for where, _, why in BLOCKS if why is not None]
    assert len(marked) <= MAX_COMPILE_ONLY, f"too many compile-only blocks: {marked}"
    for where, why in marked:
        assert why.startswith(_ALLOWED_REASONS), f"{where}: compile-only because {why!r}"


def test_every_page_is_in_the_nav():
    """A page left out of the nav would have its blocks skipped here (mkdocs warns too)."""
    in_nav = {p.name for p in nav_pages()}
    on_disk = {p.name for p in PAGES.glob("*.md")}
    assert on_disk == in_nav, f"pages not in the nav: {sorted(on_disk - in_nav)}; " + (
        f"nav entries without a page: {sorted(in_nav - on_disk)}"
    )
    assert len(nav_pages()) == len(in_nav), "a page appears twice in the nav"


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
def test_doc_blocks_run_as_printed(tmp_path):
    pytest.importorskip("jaxmocap.sim")
    env = _child_env()
    failures, timings = [], []
    for k, (where, src, why) in enumerate(BLOCKS):
        if why is not None:
            continue
        script = tmp_path / f"block_{k:02d}_{Path(where.split(':')[0]).stem}.py"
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
        timings.append(f"{where} {time.perf_counter() - t0:.1f} s")
        if proc.returncode != 0:
            failures.append(f"{where} exit {proc.returncode}\n{proc.stderr[-3000:]}")
    print("\n".join(timings))
    assert not failures, "\n\n".join(failures)
