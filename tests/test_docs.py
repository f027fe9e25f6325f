"""The documentation pages (``jaxmocap/docs/``) build, link and point at what exists.

- ``mkdocs build --strict`` passes: a broken link between pages, a missing anchor, a page left
  out of the nav or a dead link to a results file fails it (and a page with a broken link is
  shown to fail it, so the check can fail);
- every repository path the pages name in code spans (``jaxmocap/...``, ``tests/...``,
  ``benchmarks/...``, ``notebooks/...``) exists, so the index's map of where each stage's code
  and tests live cannot go stale silently;
- README.md's relative links reach existing files and, on the pages, existing headings;
- ``benchmarks.md`` is what ``benchmarks/docs_page.py`` writes from the committed results.

The code blocks of the pages run in ``tests/test_readme.py``, beside the README's.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "jaxmocap" / "docs"
CONFIG = DOCS / "mkdocs.yml"
PAGES = DOCS / "pages"
README = ROOT / "README.md"

_PATH_SPAN = re.compile(r"`((?:jaxmocap|tests|benchmarks|notebooks)/[^`\s]*)`")
_LINK = re.compile(r"\[[^\]]*\]\((?P<target>[^)\s]+)\)")
_HEADING = re.compile(r"^(#{1,6})\s+(?P<text>.+?)\s*#*\s*$")


def _docs_page_module():
    spec = importlib.util.spec_from_file_location("docs_page", ROOT / "benchmarks" / "docs_page.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up while it runs
    spec.loader.exec_module(mod)
    return mod


def _mkdocs_build(config: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)],
        capture_output=True,
        text=True,
        timeout=300,
    )


def _need_mkdocs():
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip(
            "mkdocs is not importable (it comes with the dev extra: pip install -e '.[dev]')"
        )


def test_docs_build_strict(tmp_path):
    _need_mkdocs()
    site = tmp_path / "site"
    proc = _mkdocs_build(CONFIG, site)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stderr[-4000:]}"
    for page in PAGES.glob("*.md"):
        assert (site / page.with_suffix(".html").name).is_file(), f"{page.name} not built"
    # the hook put the results files into the site, where benchmarks.md links to them
    assert (site / "results" / "bench_broad.html").is_file()  # rendered
    assert (site / "results" / "bench_broad.json").is_file()  # copied as is


def test_strict_build_fails_on_a_broken_link(tmp_path):
    """The same build on a copy whose index links to a missing page and a missing anchor."""
    _need_mkdocs()
    copy = tmp_path / "repo" / "jaxmocap" / "docs"
    shutil.copytree(DOCS, copy)
    (tmp_path / "repo" / "benchmarks").mkdir()
    (tmp_path / "repo" / "benchmarks" / "results").symlink_to(ROOT / "benchmarks" / "results")
    index = copy / "pages" / "index.md"
    index.write_text(
        index.read_text() + "\n[gone](no-such-page.md) [anchor](gait.md#no-such-heading)\n"
    )
    proc = _mkdocs_build(copy / "mkdocs.yml", tmp_path / "site")
    assert proc.returncode != 0
    assert "no-such-page.md" in proc.stderr and "#no-such-heading" in proc.stderr, proc.stderr


def test_paths_named_in_pages_exist():
    missing = []
    for page in sorted(PAGES.glob("*.md")):
        for lineno, line in enumerate(page.read_text().splitlines(), 1):
            for m in _PATH_SPAN.finditer(line):
                path = m[1]
                if any(c in path for c in "<>*{}"):
                    continue  # a pattern (benchmarks/results/<name>.md), not a path
                if not (ROOT / path).exists():
                    missing.append(f"{page.relative_to(ROOT)}:{lineno}: {path}")
    assert not missing, "paths named in the docs that do not exist:\n" + "\n".join(missing)


def test_index_names_a_test_file_for_every_stage():
    """Each row of the index's stage table names the stage's code and at least one test."""
    text = (PAGES / "index.md").read_text()
    rows = [
        r for r in text.split("## Where each stage lives")[1].splitlines() if r.startswith("| ")
    ]
    rows = [r for r in rows[1:] if not r.startswith("|---")]  # header, rule
    assert len(rows) >= 12, rows
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split(" | ")]
        assert len(cells) == 4, row
        assert "`jaxmocap/" in cells[2] or "`benchmarks/" in cells[2], f"no code path: {row}"
        assert "`tests/" in cells[3], f"no test file: {row}"


def _slug(text: str) -> str:
    """The anchor MkDocs gives a heading (Python-Markdown's toc slugify, default separator)."""
    try:
        from markdown.extensions.toc import slugify
    except ImportError:  # markdown comes with mkdocs; the same rule written out
        value = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
        value = re.sub(r"[^\w\s-]", "", value).strip().lower()
        return re.sub(r"[-\s]+", "-", value)
    return slugify(text, "-")


def _anchors(page: Path) -> set[str]:
    out, fence = set(), False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and (m := _HEADING.match(line)):
            out.add(_slug(re.sub(r"[`*]", "", m["text"])))
    return out


def test_readme_links_resolve():
    bad = []
    for lineno, line in enumerate(README.read_text().splitlines(), 1):
        for m in _LINK.finditer(line):
            target = m["target"]
            if re.match(r"^[a-z]+:", target) or target.startswith("#"):
                continue
            path, _, anchor = target.partition("#")
            file = ROOT / path
            if not file.exists():
                bad.append(f"README.md:{lineno}: {target} (no such file)")
            elif anchor and file.suffix == ".md" and anchor not in _anchors(file):
                bad.append(f"README.md:{lineno}: {target} (no heading #{anchor} in {path})")
    assert not bad, "\n".join(bad)


def test_anchor_rule_matches_known_headings():
    """The slug rule of the README link check, on headings whose anchors MkDocs gives."""
    assert _slug("What jaxmocap process writes") == "what-jaxmocap-process-writes"
    assert (
        _slug("Posterior on the pipeline's own outputs") == "posterior-on-the-pipelines-own-outputs"
    )
    assert _slug("bench_io") == "bench_io"
    assert "where-each-stage-lives-and-its-tests" in _anchors(PAGES / "index.md")


def test_benchmarks_page_is_up_to_date():
    mod = _docs_page_module()
    page = PAGES / "benchmarks.md"
    assert page.read_text() == mod.render(), (
        "jaxmocap/docs/pages/benchmarks.md is out of date with benchmarks/results/: "
        "run .venv/bin/python benchmarks/docs_page.py"
    )
    # every results file has its section, with a link to the file
    for results in (ROOT / "benchmarks" / "results").glob("*.md"):
        assert f"## {results.stem}\n" in page.read_text()
        assert f"(results/{results.name})" in page.read_text()


def test_docs_page_reads_title_device_and_headline(tmp_path):
    mod = _docs_page_module()
    rows = "\n".join(f"| r{i} | {i} |" for i in range(mod.MAX_ROWS + 3))
    text = (
        "# bench_x: a title\n\nSome setup. Device: cpu:0; jax 0.10.2.\n\n"
        "| a | b |\n|---|---|\n| first table | 0 |\n\n"
        f"## Headline (means)\n\n| k | v |\n|---|---|\n{rows}\n"
    )
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "bench_x_gpu.md").write_text(text)
    (tmp_path / "bench_x.py").write_text("")
    r = mod.read_results(tmp_path / "results" / "bench_x_gpu.md")
    assert r.title == "bench_x: a title"
    assert r.device == "Device: cpu:0; jax 0.10.2."
    assert r.table[0] == "| k | v |" and r.table[2] == "| r0 | 0 |"
    assert len(r.table) == 2 + mod.MAX_ROWS and r.rows_left == 3
    assert r.script == "bench_x.py" and not r.has_json
    # the device named only in the title; no table at all
    (tmp_path / "results" / "bench_y.md").write_text("# speed (gpu: H100, 16 cpus)\n\ntext.\n")
    r = mod.read_results(tmp_path / "results" / "bench_y.md")
    assert r.device == "gpu: H100, 16 cpus" and r.table == [] and r.script is None
    page = mod.render(tmp_path / "results")
    assert "## bench_x_gpu" in page and "… and 3 more rows in the file." in page
    assert "(no table in the file)" in page
    (tmp_path / "results" / "bad.md").write_text("no title here\n")
    with pytest.raises(ValueError, match="bad.md"):
        mod.read_results(tmp_path / "results" / "bad.md")
