"""Cohorts: many trial files through :func:`jaxmocap.pipeline.process`, compiled per length bucket.

``process_cohort(paths, config, out_dir) -> CohortResult`` finds the trials (files, folders,
glob patterns, manifests), reads each, checks it against the config before any filter runs,
processes the trials bucket by bucket (:func:`jaxmocap.pipeline.bucket_length`: trials padded
at the end to the bucket length share each stage's compiled code), writes per-trial results,
a cohort table (one row per trial, Parquet and CSV) and a cohort report (PNG plots). One bad
trial never stops the cohort: it gets ``status = "failed"`` and its reason.

Resuming: ``out_dir/done.json`` records, per finished trial, the SHA-256 of its input files, the
configuration's fingerprint and its cohort row; a trial whose inputs and configuration are
unchanged and whose result files exist is not processed again (unless ``force``), and the
cohort table and report are rebuilt from the same rows and result files, so a resumed run
writes the same output.

Nothing here writes over an input: every output path is checked against the resolved paths of
all inputs (trial tables, sidecars, manifests, subject records), and files are written to a
temporary name in the same folder and moved into place (``os.replace``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import atomic_write_bytes as _atomic_write_bytes
from ._cohort_inputs import TrialSpec, check_trial, discover_trials, read_spec
from ._cohort_outputs import (
    DONE_FILE,
    cohort_row,
    config_fingerprint,
    failed_row,
    load_done,
    planned_outputs,
    refuse_clash,
    sha256_of,
    write_results_safe,
    write_table,
)

__all__ = ["CohortResult", "process_cohort"]


@dataclasses.dataclass(frozen=True)
class CohortResult:
    """What :func:`process_cohort` did.

    Attributes:
        rows: one dict per trial (keys :data:`COHORT_COLUMNS`), in cohort order.
        out_dir: the output folder.
        paths: ``{"table_csv", "table_parquet", "report_png", "summary"}`` written.
        n_processed: trials processed in this run; ``n_resumed``: finished before, skipped.
        compilations: XLA compilations in this run (backend compiles; persistent-cache hits
            are not compilations); ``compile_s``: their total seconds.
        cache_hits: executables loaded from the persistent compilation cache.
        buckets: bucket length (samples) → number of trials.
        cache_clears: times the in-memory executables were dropped to stay under
            ``vm.max_map_count``.
        wall_s: wall time of the run (s).
    """

    rows: tuple[dict[str, Any], ...]
    out_dir: Path
    paths: dict[str, Path]
    n_processed: int
    n_resumed: int
    compilations: int
    compile_s: float
    cache_hits: int
    buckets: dict[int, int]
    cache_clears: int
    wall_s: float

    @property
    def n_failed(self) -> int:
        return sum(r["status"] == "failed" for r in self.rows)

    @property
    def ok(self) -> bool:
        """``True`` when no trial failed."""
        return self.n_failed == 0


# --------------------------------------------------------------------------------------------
# compilation accounting and the mapping budget
# --------------------------------------------------------------------------------------------


class _CompileCounter:
    """Counts XLA backend compilations and persistent-cache hits while active."""

    def __init__(self) -> None:
        self.compilations = 0
        self.compile_s = 0.0
        self.cache_hits = 0

    def _duration(self, event: str, duration: float, **kw: Any) -> None:
        if event == "/jax/core/compile/backend_compile_duration":
            self.compilations += 1
            self.compile_s += float(duration)

    def _event(self, event: str, **kw: Any) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            self.cache_hits += 1

    def __enter__(self) -> _CompileCounter:
        import jax.monitoring as mon

        mon.register_event_duration_secs_listener(self._duration)
        mon.register_event_listener(self._event)
        return self

    def __exit__(self, *exc: Any) -> None:
        import jax.monitoring as mon

        with contextlib.suppress(Exception):
            mon.unregister_event_duration_listener(self._duration)
        with contextlib.suppress(Exception):
            mon.unregister_event_listener(self._event)


def map_count() -> tuple[int, int] | None:
    """``(mappings of this process, vm.max_map_count)`` on Linux, else ``None``."""
    try:
        with open("/proc/self/maps", "rb") as f:
            n = sum(1 for _ in f)
        limit = int(Path("/proc/sys/vm/max_map_count").read_text())
    except (OSError, ValueError):
        return None
    return n, limit


# --------------------------------------------------------------------------------------------
# the cohort
# --------------------------------------------------------------------------------------------


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency of the cli extra
        return None
    return tqdm(total=total, unit="trial", file=sys.stderr, dynamic_ncols=True)


PRELOAD_BYTES = 2 * 2**30
"""Trials read by the cohort's first check are kept for processing up to this many bytes of
sensor arrays (so that a cohort of this size is read once)."""


def _trial_bytes(trial) -> int:
    """Bytes of a trial's sensor and reference arrays."""
    n = 0
    for sen in trial.sensors.values():
        for x in (sen.acc, sen.gyr, sen.mag):
            n += 0 if x is None else int(np.asarray(x).nbytes)
    for x in trial.reference.values():
        n += int(np.asarray(x).nbytes)
    return n


def process_cohort(
    paths: Iterable[str | os.PathLike] | Sequence[TrialSpec],
    config=None,
    out_dir: str | os.PathLike = "cohort_results",
    *,
    force: bool = False,
    plots: bool = True,
    report: bool = True,
    require: str = "gait",
    bucket: bool = True,
    progress: bool = False,
    prepare: Callable[[Any], Any] | None = None,
    map_fraction: float = 0.5,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
    fingerprint_extra: Mapping[str, Any] | None = None,
    scheduler: Any = None,
    batch: bool = True,
    chunk_trials: int = 16,
    devices: Sequence[Any] | None = None,
) -> CohortResult:
    """Process every trial of a cohort; one bad trial is reported, never fatal.

    Args:
        paths: files, folders, glob patterns or manifests (:func:`discover_trials`), or
            :class:`TrialSpec` s.
        config: :class:`~jaxmocap.pipeline.ProcessConfig` (default ``ProcessConfig()``).
        out_dir: output folder: ``trials/<name>.csv|.json|_trajectory.png|_phases.png`` per
            trial, ``cohort.csv``, ``cohort.parquet``, ``cohort.json``, ``cohort_report.png``,
            ``done.json``.
        force: process every trial, even those finished before with the same inputs/config.
        plots: per-trial plots; ``report``: the cohort report PNG (both need matplotlib).
        require: sensors a trial needs (:func:`check_trial`).
        bucket: pad each trial to its length bucket (:func:`jaxmocap.pipeline.bucket_length`).
        progress: show a tqdm progress bar (rate, ETA) on stderr.
        prepare: ``trial -> trial`` applied after reading (e.g. sensor calibration).
        map_fraction: drop compiled executables (``jax.clear_caches()``) between buckets when
            the process's memory mappings pass this fraction of ``vm.max_map_count``.
        on_trial: called with each row as it is finished (e.g. to print failures).
        fingerprint_extra: options outside ``config`` that change results (kept in the
            resume fingerprint).
        scheduler: a Dask distributed scheduler address (``"tcp://host:8786"``) or a
            ``distributed.Client``: the chunks of each bucket are processed on the cluster's
            workers (same code; each worker turns on float64 if this process computes in it
            and uses this process's persistent compilation cache folder), which read the
            trials and write the per-trial results themselves: inputs and ``out_dir`` must be
            visible to the workers at the same paths (a shared filesystem). The cohort table,
            report, ``done.json`` and the returned rows are gathered here, as in a local run.
            ``None`` (default): in this process.
        batch: with ``bucket``, run the orientation filter of all sensors of all trials of a
            chunk in one batched call (:func:`jaxmocap._bucket.bucket_orientations`), sharded
            over ``devices`` where there are several, and the chunk's foot INS in one vmapped
            call per stage (:func:`jaxmocap.pipeline.process_batch`); else per trial.
        chunk_trials: at most this many trials of one bucket are read, batched and processed
            together; also the unit of work sent to a Dask worker. Memory grows with it: every
            trial of a chunk holds its inputs and intermediate stages while the chunk's batched
            calls run, and the next chunk's batched orientation (its stacked inputs and
            output) runs beside them: a few hundred MB per five-minute, seven-sensor, 100 Hz
            trial (the peaks measured are in ``benchmarks/results/bench_cohort*.md``). On a
            CPU the batched filters are compute-bound beyond a few trials; a GPU gains from
            larger chunks.
        devices: JAX devices for the batched orientation (default ``jax.devices()``).

    Returns:
        :class:`CohortResult`.

    Raises:
        OutputClashError: ``out_dir`` would write over an input file (nothing is processed).
        FileNotFoundError: a path that names nothing.
    """
    from .pipeline import ProcessConfig, bucket_length

    t_start = time.perf_counter()
    config = ProcessConfig() if config is None else config
    if config.displacement.smoother is not None:
        raise ValueError(
            "process_cohort: DisplacementConfig.smoother (the whole-trial smoother) compiles "
            "once per trial length, which a cohort of many lengths cannot afford; process the "
            "cohort without it and smooth single trials with jaxmocap.displacement.smooth_trial"
        )
    items = list(paths)
    if items and all(isinstance(x, TrialSpec) for x in items):
        specs, manifests = list(items), []  # type: ignore[arg-type]
    else:
        specs, manifests = discover_trials(items)  # type: ignore[arg-type]
    out_dir = Path(out_dir)
    all_inputs = [p for s in specs for p in s.inputs()] + [m.resolve() for m in manifests]
    trials_dir = out_dir / "trials"
    fixed = [out_dir / n for n in ("cohort.csv", "cohort.parquet", "cohort.json")]
    fixed += [out_dir / "cohort_report.png", out_dir / DONE_FILE]
    per_trial = [p for s in specs for p in planned_outputs(trials_dir / f"{s.name}.csv")]
    refuse_clash(fixed + per_trial, all_inputs)
    out_dir.mkdir(parents=True, exist_ok=True)

    fp = config_fingerprint(config, {"require": require, **dict(fingerprint_extra or {})})
    done_path = out_dir / DONE_FILE
    done = {} if force else load_done(done_path)
    rows: dict[str, dict[str, Any]] = {}
    hashes: dict[str, str] = {}
    todo: list[TrialSpec] = []
    n_resumed = 0
    for s in specs:
        try:
            hashes[s.name] = sha256_of(s.inputs()) if s.path.exists() else ""
        except OSError:
            hashes[s.name] = ""
        d = done.get(s.name)
        outs = planned_outputs(trials_dir / f"{s.name}.csv", plots=plots)[:2]
        if (
            d is not None
            and hashes[s.name]
            and d.get("sha256") == hashes[s.name]
            and d.get("config") == fp
            and d.get("row", {}).get("status") == "ok"
            and all(p.exists() for p in outs)
        ):
            rows[s.name] = d["row"]
            n_resumed += 1
        else:
            todo.append(s)

    bar = _progress(len(specs), progress)
    if bar is not None:
        bar.update(n_resumed)
    new_done = {k: v for k, v in done.items() if k in {s.name for s in specs}}

    def finish(spec: TrialSpec, row: dict[str, Any]) -> None:
        rows[spec.name] = row
        if row["status"] == "ok":
            new_done[spec.name] = {"sha256": hashes[spec.name], "config": fp, "row": row}
        else:
            new_done.pop(spec.name, None)
        _atomic_write_bytes(
            done_path, json.dumps({"trials": new_done}, indent=1, sort_keys=True).encode()
        )
        if on_trial is not None:
            on_trial(row)
        if bar is not None:
            bar.update(1)

    # read and check every remaining trial first (cheap, before any filter runs), then
    # process the readable ones bucket by bucket, shortest first
    ready: list[tuple[int, TrialSpec]] = []
    # trials read by this check are kept for their chunk, up to PRELOAD_BYTES (a local run;
    # Dask workers read their own): a cohort that fits is read once, a larger one re-reads
    # the rest in its chunks
    preloaded: dict[str, tuple[Any, list[str]]] = {}
    kept = 0
    for s in todo:
        try:
            trial, warns = read_spec(s)
            check_trial(trial, config, require=require)
            ready.append((trial.n_samples, s))
            size = _trial_bytes(trial)
            if scheduler is None and kept + size <= PRELOAD_BYTES:
                preloaded[s.name] = (trial, warns)
                kept += size
        except Exception as err:  # noqa: BLE001 - the cohort reports, never dies
            finish(s, failed_row(s, _reason(err)))
        finally:
            trial = None
    ready.sort(key=lambda x: (bucket_length(x[0]) if bucket else x[0], x[1].name))
    buckets: dict[int, int] = {}
    chunks: list[tuple[int, list[TrialSpec]]] = []
    for n0, s in ready:
        b = bucket_length(n0) if bucket else n0
        buckets[b] = buckets.get(b, 0) + 1
        if chunks and chunks[-1][0] == b and len(chunks[-1][1]) < max(1, int(chunk_trials)):
            chunks[-1][1].append(s)
        else:
            chunks.append((b, [s]))
    by_name = {s.name: s for s in specs}
    job = _ChunkJob(
        config=config,
        out_dir=out_dir,
        inputs=tuple(all_inputs),
        plots=plots,
        prepare=prepare,
        bucket=bucket,
        batch=batch,
        map_fraction=map_fraction,
    )
    cache_clears = 0
    if scheduler is None:
        with _CompileCounter() as cc:
            cache_clears = _run_local(
                job,
                chunks,
                lambda n, r: finish(by_name[n], r),
                preloaded,
                devices,
                map_fraction,
            )
        n_comp, comp_s, hits = cc.compilations, cc.compile_s, cc.cache_hits
    else:
        n_comp, comp_s, hits, cache_clears = _run_on_cluster(
            scheduler, job, chunks, lambda n, r: finish(by_name[n], r)
        )
    if bar is not None:
        bar.close()

    ordered = tuple(rows[s.name] for s in specs)
    paths_out = {"table_csv": out_dir / "cohort.csv", "table_parquet": out_dir / "cohort.parquet"}
    write_table(ordered, paths_out["table_csv"], paths_out["table_parquet"])
    if report:
        try:
            from ._cohort_report import plot_cohort

            paths_out["report_png"] = plot_cohort(ordered, out_dir, out_dir / "cohort_report.png")
        except ImportError:  # pragma: no cover - matplotlib missing
            pass
        except Exception as err:  # noqa: BLE001 - a plot never loses the cohort's results
            print(f"jaxmocap: cohort report not written: {_reason(err)}", file=sys.stderr)
    wall = time.perf_counter() - t_start
    summary = {
        "trials": len(ordered),
        "ok": sum(r["status"] == "ok" for r in ordered),
        "failed": sum(r["status"] == "failed" for r in ordered),
        "buckets_samples": sorted({r["bucket_samples"] for r in ordered if r["bucket_samples"]}),
        "config": fp,
    }
    # run-specific numbers (compilations, time) are printed and returned, not written, so that
    # a resumed run writes the same files
    _atomic_write_bytes(out_dir / "cohort.json", json.dumps(summary, indent=2).encode())
    paths_out["summary"] = out_dir / "cohort.json"
    return CohortResult(
        rows=ordered,
        out_dir=out_dir,
        paths=paths_out,
        n_processed=len(todo),
        n_resumed=n_resumed,
        # the backend-compile event also wraps loads from the persistent cache: not compiles
        compilations=max(0, n_comp - hits),
        compile_s=comp_s,
        cache_hits=hits,
        buckets=buckets,
        cache_clears=cache_clears,
        wall_s=wall,
    )


@dataclasses.dataclass(frozen=True)
class _ChunkJob:
    """How every chunk of a cohort is processed: the same here and on a Dask worker."""

    config: Any
    out_dir: Path
    inputs: tuple[Path, ...]
    plots: bool
    prepare: Callable[[Any], Any] | None
    bucket: bool
    batch: bool
    map_fraction: float

    def run(
        self,
        b: int,
        members: Sequence[TrialSpec],
        *,
        devices: Sequence[Any] | None = None,
        finish: Callable[[str, dict[str, Any]], None],
        preloaded: dict[str, tuple[Any, list[str]]] | None = None,
    ) -> None:
        """Read, (batch-)orient, process and write the trials ``members`` of bucket ``b``;
        ``finish(name, row)`` for each, failures included (never raises for one trial)."""
        loaded = self.load(members, finish, preloaded)
        q_all = self.orient(b, loaded, devices)
        for name, row in self.write(b, loaded, self.compute(loaded, q_all)):
            finish(name, row)

    def load(
        self,
        members: Sequence[TrialSpec],
        finish: Callable[[str, dict[str, Any]], None],
        preloaded: dict[str, tuple[Any, list[str]]] | None = None,
    ) -> list[tuple[TrialSpec, Any, list[str]]]:
        """``(spec, trial, reader warnings)`` of the readable ``members``; ``finish`` for the
        others."""
        loaded: list[tuple[TrialSpec, Any, list[str]]] = []
        for s in members:
            try:
                # read by the cohort's check already (popped: memory goes with the chunk)
                got = None if preloaded is None else preloaded.pop(s.name, None)
                trial, warns = got if got is not None else read_spec(s)
                if self.prepare is not None:
                    trial = self.prepare(trial)
                loaded.append((s, trial, warns))
            except Exception as err:  # noqa: BLE001 - the cohort reports, never dies
                finish(s.name, failed_row(s, _reason(err)))
        return loaded

    def orient(
        self,
        b: int,
        loaded: Sequence[tuple[TrialSpec, Any, list[str]]],
        devices: Sequence[Any] | None = None,
    ) -> list[Any]:
        """The chunk's orientations in one batched call (``None`` per trial where
        :func:`jaxmocap.pipeline.process` runs its own)."""
        q_all: list[Any] = [None] * len(loaded)
        if self.bucket and self.batch and loaded:
            from ._bucket import bucket_orientations

            try:
                q_all = bucket_orientations(
                    [tr for _, tr, _ in loaded], self.config, b, devices=devices
                )
            except Exception:  # noqa: BLE001 - per trial instead, where errors are named
                q_all = [None] * len(loaded)
        return q_all

    def compute(
        self, loaded: Sequence[tuple[TrialSpec, Any, list[str]]], q_all: Sequence[Any]
    ) -> list[Any]:
        """Per trial, its :class:`~jaxmocap.pipeline.Result` or the exception that stopped it."""
        from .pipeline import process, process_batch

        trials = [tr for _, tr, _ in loaded]
        if self.bucket and self.batch and len(trials) > 1:  # the chunk's foot INS vmapped
            return process_batch(trials, self.config, bucket=self.bucket, q_world_sensors=q_all)
        results: list[Any] = []
        for trial, q in zip(trials, q_all):
            try:
                results.append(process(trial, self.config, bucket=self.bucket, _q_world_sensor=q))
            except Exception as err:  # noqa: BLE001 - the cohort reports, never dies
                results.append(err)
        return results

    def write(
        self,
        b: int,
        loaded: Sequence[tuple[TrialSpec, Any, list[str]]],
        results: Sequence[Any],
    ) -> list[tuple[str, dict[str, Any]]]:
        """Write each trial's results; its ``(name, cohort row)`` (failures included)."""
        from ._notes import named

        rows: list[tuple[str, dict[str, Any]]] = []
        for (s, trial, warns), res in zip(loaded, results):
            try:
                if isinstance(res, Exception):
                    raise res
                # the reader's findings, then the pipeline's, each naming the trial file (as
                # the one-trial command does)
                named_w = [*warns, *(named(w, str(s.path)) for w in res.warnings)]
                summary = {**res.summary, "warnings": named_w}
                res = dataclasses.replace(res, summary=summary, warnings=tuple(named_w))
                rel = f"trials/{s.name}.csv"
                write_results_safe(res, self.out_dir / rel, inputs=self.inputs, plots=self.plots)
                rows.append((s.name, cohort_row(s, res, trial.n_samples, b, rel)))
            except Exception as err:  # noqa: BLE001 - the cohort reports, never dies
                rows.append((s.name, failed_row(s, _reason(err))))
        return rows


def _run_local(
    job: _ChunkJob,
    chunks: Sequence[tuple[int, list[TrialSpec]]],
    finish: Callable[[str, dict[str, Any]], None],
    preloaded: dict[str, tuple[Any, list[str]]],
    devices: Sequence[Any] | None,
    map_fraction: float,
) -> int:
    """The chunks in this process, as a three-stage pipeline; returns the cache clears.

    The batched orientation of chunk ``i + 1`` runs in a worker thread while this thread runs
    chunk ``i``'s remaining stages, and a second worker writes chunk ``i``'s result files
    beside chunk ``i + 2``'s orientation (they are written, and chunk ``i``'s results freed,
    before chunk ``i + 1``'s other stages start, so that one chunk's intermediate stages and
    results are in memory at a time): XLA and the Parquet/CSV writers release the GIL, and
    the orientation scan (one thread) and the per-trial stages otherwise leave a core idle.
    Every chunk gets the same calls as :meth:`_ChunkJob.run`, so the results are the same.
    Where the next chunk is of another bucket and this process's memory mappings pass
    ``map_fraction`` of ``vm.max_map_count``, the compiled executables are dropped
    (``jax.clear_caches()``) before it, with nothing in flight.
    """
    import concurrent.futures as cf

    import jax

    def over_budget() -> bool:
        mc = map_count()
        return mc is not None and mc[0] > map_fraction * mc[1]

    clears = 0
    with (
        cf.ThreadPoolExecutor(1, thread_name_prefix="jaxmocap-orient") as orient_pool,
        cf.ThreadPoolExecutor(1, thread_name_prefix="jaxmocap-write") as write_pool,
    ):
        writes: list[cf.Future] = []

        def drain(keep: int = 0) -> None:
            """Finish the rows of all but the last ``keep`` chunks' writes (in order)."""
            while len(writes) > keep:
                for name, row in writes.pop(0).result():
                    finish(name, row)

        def start(i: int) -> tuple[Any, cf.Future]:
            b, members = chunks[i]
            loaded = job.load(members, finish, preloaded)
            return loaded, orient_pool.submit(job.orient, b, loaded, devices)

        nxt = start(0) if chunks else None
        for i, (b, _) in enumerate(chunks):
            assert nxt is not None
            loaded, q_fut = nxt
            q_all = q_fut.result()
            nxt = None
            last = i + 1 == len(chunks)
            # a bucket change past the mapping budget waits for this chunk (see above)
            clear = not last and chunks[i + 1][0] != b and over_budget()
            if not last and not clear:
                nxt = start(i + 1)
            # the last chunk's files are written beside the next chunk's orientation, and its
            # results freed, before this chunk's stages fill memory
            drain()
            results = job.compute(loaded, q_all)
            writes.append(write_pool.submit(job.write, b, loaded, results))
            loaded = results = q_all = None  # type: ignore[assignment]
            if clear:
                drain()
                jax.clear_caches()  # frees executables (and their mappings)
                clears += 1
                nxt = start(i + 1)
        drain()
    return clears


def _worker_setup(x64: bool, cache_dir: str | None) -> None:
    """On a Dask worker: the driver's float64 choice and persistent compilation cache (as the
    command line sets them), before any array is made."""
    import jax

    if x64 and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    if cache_dir and jax.config.jax_compilation_cache_dir != cache_dir:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


def _cluster_chunk(
    job: _ChunkJob, b: int, members: list[TrialSpec], x64: bool, cache_dir: str | None
) -> dict[str, Any]:
    """One chunk on a Dask worker: ``{"rows": [(name, row)], "compilations", "compile_s",
    "cache_hits", "cache_clears"}`` (the worker's compilations for this chunk)."""
    import jax

    _worker_setup(x64, cache_dir)
    rows: list[tuple[str, dict[str, Any]]] = []
    with _CompileCounter() as cc:
        job.run(b, members, finish=lambda n, r: rows.append((n, r)))
    clears = 0
    mc = map_count()
    if mc is not None and mc[0] > job.map_fraction * mc[1]:
        jax.clear_caches()  # this worker's executables, before its next bucket fills more
        clears = 1
    return {
        "rows": rows,
        "compilations": cc.compilations,
        "compile_s": cc.compile_s,
        "cache_hits": cc.cache_hits,
        "cache_clears": clears,
    }


def _run_on_cluster(
    scheduler: Any,
    job: _ChunkJob,
    chunks: list[tuple[int, list[TrialSpec]]],
    finish: Callable[[str, dict[str, Any]], None],
) -> tuple[int, float, int, int]:
    """Send the chunks to a Dask cluster (address or ``Client``), finish rows as chunks
    complete; returns the summed ``(compilations, compile_s, cache_hits, cache_clears)``."""
    import jax

    try:
        from distributed import Client, as_completed
    except ImportError as err:  # pragma: no cover - the dask extra
        raise ImportError(
            "scheduler= needs Dask distributed: pip install 'jaxmocap[dask]'"
        ) from err
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    x64 = bool(jax.config.jax_enable_x64)
    cache_dir = jax.config.jax_compilation_cache_dir or None
    totals = [0, 0.0, 0, 0]
    try:
        futures = [
            client.submit(_cluster_chunk, job, b, m, x64, cache_dir, pure=False) for b, m in chunks
        ]
        for fut in as_completed(futures):
            out = fut.result()
            for name, row in out["rows"]:
                finish(name, row)
            totals[0] += out["compilations"]
            totals[1] += out["compile_s"]
            totals[2] += out["cache_hits"]
            totals[3] += out["cache_clears"]
    finally:
        if own:
            client.close()
    return int(totals[0]), float(totals[1]), int(totals[2]), int(totals[3])


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else ""
    kind = type(err).__name__
    return f"{kind}: {text}" if text else kind
