"""MkDocs hook: the benchmark results files become part of the site.

``benchmarks/results/*.md`` and ``*.json`` (written by the benchmark scripts) are added to the
build under ``results/``, so ``benchmarks.md`` (generated from them by
``benchmarks/docs_page.py``) links to each file and ``mkdocs build --strict`` checks those links.
Outside a checkout (an installed package has no ``benchmarks/``) nothing is added.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File, Files, InclusionLevel


def results_dir(config_file: str) -> Path:
    """``benchmarks/results`` of the checkout that holds ``jaxmocap/docs/mkdocs.yml``."""
    return Path(config_file).resolve().parents[2] / "benchmarks" / "results"


def on_files(files: Files, config) -> Files:
    results = results_dir(config["config_file_path"])
    if not results.is_dir():
        return files
    for path in sorted([*results.glob("*.md"), *results.glob("*.json")]):
        files.append(
            File.generated(
                config,
                f"results/{path.name}",
                abs_src_path=str(path),
                inclusion=InclusionLevel.NOT_IN_NAV,
            )
        )
    return files
