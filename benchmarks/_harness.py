"""The benchmarks' shared plumbing: environment, device line, timing, results files, options.

Every ``benchmarks/bench_<name>.py`` measures its own thing; what they share lives here, so that
every results file is written the same way:

- :func:`environment`: versions (python, jax, jaxlib, numpy, jaxmocap and the peers a script
  names), the JAX device (platform, kind, count), the host (machine, processor, CPU count,
  platform string) and its load average at the start (the machine may be shared);
- :func:`device_line`: the one markdown line that follows every results file's title (``Device:
  cpu ...``; ``benchmarks/docs_page.py`` shows it on the benchmarks page);
- :func:`results_suffix`: ``""`` on CPU, ``"_gpu"`` on a GPU (``bench_x.md`` beside
  ``bench_x_gpu.md``), unless a suffix is given;
- :func:`best_time`: warm-up calls (compile) apart from the best of ``repeats`` timed calls, each
  ended by :func:`jax.block_until_ready`, wall and process CPU time;
- :func:`write_results`: ``<name><suffix>.json`` and ``.md``, each written atomically (a
  temporary file in the same folder, then a rename), the JSON as one envelope::

      {"benchmark": name, "command": "python benchmarks/<file> <args>",
       "environment": {...}, "results": {...}}

- :func:`read_results` / :func:`write_markdown`: a results JSON's parts, and only its markdown
  rewritten (``--markdown-only``);
- :func:`add_common_options`: the options every benchmark spells the same way (``--repeats``,
  ``--out-dir``, ``--suffix``, ``--no-progress``); :func:`add_rate_option`: the sampling rate
  (``--sampling-rate-hz``, older ``--rate-hz`` and ``--rate``);
- :func:`require_data` / :func:`require_module`: a missing data set or optional peer ends the
  run at its start with a message that names it, not with a traceback half-way through.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.metadata
import json
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS = HERE / "results"
"""Where the committed results files live (the default of ``--out-dir``)."""
DATA = Path(os.environ.get("JAXMOCAP_SHARED_DATA", REPO.parent / "shared" / "data"))
"""The shared data folder (``JAXMOCAP_SHARED_DATA`` or ``../shared/data``)."""

__all__ = [
    "DATA",
    "RESULTS",
    "Timing",
    "add_common_options",
    "add_rate_option",
    "best_time",
    "command_line",
    "device_line",
    "environment",
    "require_data",
    "read_results",
    "require_module",
    "results_suffix",
    "write_markdown",
    "write_results",
]


def _version(module: str) -> str | None:
    """The version of an importable module (``None`` if it is not installed)."""
    try:
        mod = importlib.import_module(module)
    except ImportError:
        return None
    v = getattr(mod, "__version__", None)
    if isinstance(v, str):
        return v
    try:  # some packages (vqf, imufusion) have no __version__: ask their distribution
        return importlib.metadata.version(module.split(".")[0])
    except importlib.metadata.PackageNotFoundError:
        return "installed (version unknown)"


def _cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), else what :mod:`platform` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def environment(extra_modules: Iterable[str] = ()) -> dict[str, Any]:
    """Where and with what a benchmark runs; call it at the start (the load average is now's).

    Args:
        extra_modules: peers or dependencies whose versions the results depend on (e.g.
            ``("scipy", "vqf")``); one that is not installed is recorded as ``None``.

    Returns:
        ``{"versions": {...}, "device": {"platform", "kind", "count"}, "host": {"machine",
        "processor", "cpu_count", "platform", "load_average_at_start"}, "x64": bool,
        "started_utc": str}`` (JSON-ready).
    """
    import jax

    load = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    versions = {"python": platform.python_version()}
    for m in ("jax", "jaxlib", "numpy", "jaxmocap", *extra_modules):
        versions[m] = _version(m)
    devices = jax.devices()
    return {
        "versions": versions,
        "device": {
            "platform": devices[0].platform,
            "kind": devices[0].device_kind,
            "count": len(devices),
        },
        "host": {
            "machine": platform.machine(),
            "processor": _cpu_model(),
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "load_average_at_start": load,
        },
        "x64": bool(jax.config.jax_enable_x64),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "_t0": time.perf_counter(),
    }


def device_line(env: dict[str, Any]) -> str:
    """The markdown line that says where a benchmark ran (it follows the results file's title).

    One sentence: ``Device: <platform> (<kind> ×<count>); host <processor>, <n> CPU cores,
    <platform string>, 1-min load average <x> at start; float32|float64 by default; <name>
    <version>, ...``.
    """
    d, h = env["device"], env["host"]
    load = h.get("load_average_at_start")
    load_s = f", 1-min load average {load[0]:.2f} at start" if load else ""
    vers = ", ".join(f"{k} {v}" for k, v in env["versions"].items() if v is not None)
    dtype = "float64" if env.get("x64") else "float32"
    return (
        f"Device: {d['platform']} ({d['kind']} ×{d['count']}); host {h['processor']}, "
        f"{h['cpu_count']} CPU cores, {h['platform']}{load_s}; {dtype} by default; {vers}."
    )


def results_suffix(suffix: str | None = None) -> str:
    """The results files' suffix: ``suffix`` where given, else ``""`` on CPU and ``"_<platform>"``
    (``"_gpu"``) on an accelerator, so a GPU run never overwrites the CPU numbers."""
    if suffix is not None:
        return suffix
    import jax

    plat = jax.devices()[0].platform
    return "" if plat == "cpu" else f"_{plat}"


@dataclasses.dataclass(frozen=True)
class Timing:
    """What :func:`best_time` measured (seconds)."""

    value: Any
    """The last call's result (ready)."""
    first_s: float | None
    """The first warm-up call (compile + run); ``None`` without warm-up."""
    times: tuple[float, ...]
    """Wall time of each timed call."""
    cpu_times: tuple[float, ...]
    """Process CPU time (all threads) of each timed call."""

    @property
    def best_s(self) -> float:
        """The least wall time of the timed calls."""
        return min(self.times)

    @property
    def median_s(self) -> float:
        s = sorted(self.times)
        n = len(s)
        return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])

    @property
    def best_cpu_s(self) -> float:
        """The least CPU time of the timed calls (how much work a call is, whatever the load)."""
        return min(self.cpu_times)

    @property
    def cpu_of_best_s(self) -> float:
        """The CPU time of the call with the least wall time."""
        return self.cpu_times[self.times.index(self.best_s)]

    @property
    def compile_s(self) -> float | None:
        """First call minus the best steady call (``None`` without warm-up), at least 0."""
        return None if self.first_s is None else max(self.first_s - self.best_s, 0.0)


def best_time(fn: Callable[[], Any], *, repeats: int, warmup: int = 1) -> Timing:
    """Time ``fn()``: ``warmup`` calls first (the first one timed apart: compile + run), then
    ``repeats`` timed calls; every call's result goes through :func:`jax.block_until_ready`.

    Raises:
        ValueError: if ``repeats < 1`` or ``warmup < 0``.
    """
    import jax

    if repeats < 1:
        raise ValueError(f"best_time: repeats must be >= 1, got {repeats}")
    if warmup < 0:
        raise ValueError(f"best_time: warmup must be >= 0, got {warmup}")
    first = None
    out = None
    for i in range(warmup):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        if i == 0:
            first = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return Timing(out, first, tuple(times), tuple(cpu))


def _jsonable(x: Any) -> Any:
    """``json.dumps``' fallback: NumPy/JAX scalars and arrays, paths, dataclasses."""
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return repr(x)
    if isinstance(x, (set, frozenset, tuple)):
        return list(x)
    return float(x)


def _atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in its folder and a rename (the
    library's own atomic writer, :func:`jaxmocap._atomic.atomic_write_bytes`)."""
    from jaxmocap._atomic import atomic_write_bytes

    atomic_write_bytes(path, text.encode("utf-8"))


def command_line(script: str, argv: Sequence[str]) -> str:
    """``python benchmarks/<script> <args>`` (quoted for a POSIX shell)."""
    return " ".join(["python", f"benchmarks/{script}", *map(shlex.quote, argv)])


def write_results(
    name: str,
    *,
    markdown: str | Sequence[str],
    results: dict[str, Any],
    env: dict[str, Any],
    argv: Sequence[str] | None = None,
    suffix: str = "",
    out_dir: Path | str | None = None,
    script: str | None = None,
    stem: str | None = None,
    echo: bool = False,
) -> tuple[Path, Path]:
    """Write ``<out_dir>/<name><suffix>.json`` and ``.md`` atomically.

    Args:
        name: the benchmark (``"bench_io"``).
        markdown: the report (a string or its lines); its first line is the ``# `` title, and
            :func:`device_line` goes right under it.
        results: what the benchmark measured (the envelope's ``"results"``).
        env: :func:`environment` of this run; the load average and wall time at the end are
            added to the envelope's copy.
        argv: the options the script ran with (default ``sys.argv[1:]``), for ``"command"``.
        suffix: appended to the file names (:func:`results_suffix`).
        out_dir: the folder (default ``benchmarks/results``).
        script: the script's file name (default ``<name>.py``).
        stem: the file names without extension, instead of ``<name><suffix>``.
        echo: also print the markdown.

    Returns:
        ``(json path, markdown path)``.

    Raises:
        ValueError: if the markdown does not start with a ``# `` title.
    """
    lines = markdown.splitlines() if isinstance(markdown, str) else list(markdown)
    if not lines or not lines[0].startswith("# "):
        raise ValueError(f"write_results({name!r}): the markdown must start with a '# ' title")
    env = {k: v for k, v in env.items() if not k.startswith("_")} | {
        "wall_s": time.perf_counter() - env["_t0"] if "_t0" in env else None,
        "load_average_at_end": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    argv = list(sys.argv[1:] if argv is None else argv)
    envelope = {
        "benchmark": name,
        "command": command_line(script or f"{name}.py", argv),
        "environment": env,
        "results": results,
    }
    out = Path(RESULTS if out_dir is None else out_dir)
    base = stem or f"{name}{suffix}"
    js, mdp = out / f"{base}.json", out / f"{base}.md"
    text = json.dumps(envelope, indent=1, default=_jsonable, ensure_ascii=False) + "\n"
    _atomic_write(js, text)
    write_markdown(mdp, lines, env)
    if echo:
        print(mdp.read_text(encoding="utf-8"))
    print(f"wrote {js} and {mdp.name}", flush=True)
    return js, mdp


def read_results(path: Path | str) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """``(results, environment)`` of a results JSON: the envelope's parts, or for a file
    written before the envelope the whole file and ``None``."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    if isinstance(doc, dict) and {"benchmark", "environment", "results"} <= doc.keys():
        return doc["results"], doc["environment"]
    return doc, None


def write_markdown(path: Path | str, markdown: str | Sequence[str], env: dict | None) -> Path:
    """Rewrite only a results file's markdown (e.g. ``--markdown-only`` from its JSON):
    the title, :func:`device_line` of ``env`` where there is one, the rest; atomically."""
    lines = markdown.splitlines() if isinstance(markdown, str) else list(markdown)
    if not lines or not lines[0].startswith("# "):
        raise ValueError(f"write_markdown({path}): the markdown must start with a '# ' title")
    body = lines[1:]
    while body and not body[0].strip():
        body = body[1:]
    head = [lines[0], ""] + ([device_line(env), ""] if env else [])
    path = Path(path)
    _atomic_write(path, "\n".join([*head, *body]).rstrip("\n") + "\n")
    return path


def require_data(path: Path | str, what: str) -> Path:
    """``path`` if it exists, else exit with a message that says what is missing and where to
    put it (not a traceback from deep inside a reader)."""
    path = Path(path)
    if not path.exists():
        raise SystemExit(
            f"{what}: {path} not found (set JAXMOCAP_SHARED_DATA to the folder that holds "
            f"the shared data sets, default {REPO.parent / 'shared' / 'data'})"
        )
    return path


def require_module(module: str, why: str) -> Any:
    """Import an optional peer, or exit with a message naming it and what needs it."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise SystemExit(f"{why} needs the optional package {module!r} ({e}); install it") from e


def add_common_options(
    ap: argparse.ArgumentParser,
    *,
    repeats: int | None = None,
    repeats_aliases: Sequence[str] = (),
    progress: bool = False,
    out_dir_aliases: Sequence[str] = (),
    suffix_aliases: Sequence[str] = (),
) -> argparse.ArgumentParser:
    """Add the options every benchmark spells the same way.

    - ``--repeats N`` (where ``repeats`` gives its default): timed calls per measurement, the
      best is reported; ``repeats_aliases`` are older spellings kept working (``--reps``);
    - ``--out-dir DIR``: where the results files go (default ``benchmarks/results``; use a
      temporary folder for smoke runs); ``out_dir_aliases`` likewise;
    - ``--suffix S``: appended to the results file names (default ``""`` on CPU, ``"_gpu"`` on a
      GPU, :func:`results_suffix`); ``suffix_aliases`` likewise (``--tag``);
    - ``--no-progress`` (where ``progress``): no progress bar, even on a terminal.
    """
    if repeats is not None:
        ap.add_argument(
            "--repeats",
            *repeats_aliases,
            dest="repeats",
            type=int,
            default=repeats,
            help=f"timed calls per measurement, the best is reported (default {repeats})",
        )
    ap.add_argument(
        "--out-dir",
        *out_dir_aliases,
        dest="out_dir",
        type=Path,
        default=RESULTS,
        help="folder for the results files (default benchmarks/results)",
    )
    ap.add_argument(
        "--suffix",
        *suffix_aliases,
        dest="suffix",
        default=None,
        help="suffix of the results file names (default '' on CPU, '_gpu' on a GPU)",
    )
    if progress:
        ap.add_argument(
            "--no-progress",
            action="store_true",
            help="no progress bar (bars show only on a terminal anyway)",
        )
    return ap


def add_rate_option(
    ap: argparse.ArgumentParser, default: float | None, *, help: str = "sampling rate (Hz)"
) -> argparse.ArgumentParser:
    """Add ``--sampling-rate-hz`` (the library's name for a rate; ``args.sampling_rate_hz``),
    with the older spellings ``--rate-hz`` and ``--rate`` kept working."""
    ap.add_argument(
        "--sampling-rate-hz",
        "--rate-hz",
        "--rate",
        dest="sampling_rate_hz",
        type=float,
        default=default,
        help=f"{help} (default {default:g})" if default is not None else help,
    )
    return ap
