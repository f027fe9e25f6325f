"""``jaxmocap process PATH...``: the whole chain on one trial, or on a cohort of trials.

One trial file: results beside it (``TRIAL_results.csv``, ``.json``, plots) or at ``--out``.
Several trials (files, folders, glob patterns, manifests): an output folder with per-trial
results, a cohort table and a cohort report (:func:`jaxmocap.process_cohort`). The choices
offered are read from :class:`jaxmocap.pipeline.ProcessConfig`'s own validation at run time,
so the command line and Python accept the same values.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import sys
from pathlib import Path

# ProcessConfig fields offered as options: (option, field, what it chooses)
_CHOICES = (
    ("--stance", "stance", "zero-velocity stance detector"),
    ("--displacement", "displacement", "pelvis trajectory method"),
    ("--alignment", "alignment", "sensor-to-segment alignment"),
    ("--knee-zero", "knee_zero", "standing knee flexion"),
    ("--long-axis", "long_axis", "thigh/shank long axes (functional alignment)"),
    ("--heading-reference", "heading_reference", "body heading at standing"),
    ("--foot-heading", "foot_heading", "heading of the fused method's foot INS"),
    ("--support", "support", "which foot anchors the chain"),
)


@functools.cache
def accepted_values(field: str) -> tuple[str, ...]:
    """The values ``ProcessConfig`` accepts for a string choice ``field``, read from its own
    validation error (so a value added there appears here without a change)."""
    from ..pipeline import ProcessConfig

    try:
        ProcessConfig(**{field: "\x00not-a-choice"})
    except ValueError as err:
        head = str(err).split("got")[0]
        return tuple(dict.fromkeys(re.findall(r"'([^'\x00]+)'", head)))
    return ()  # pragma: no cover - the field accepts anything


def orientation_presets() -> tuple[str, ...]:
    """Names for ``--orientation`` (:data:`jaxmocap.orientation.ORIENTATION_PRESETS`)."""
    try:
        from ..orientation import ORIENTATION_PRESETS
    except ImportError:  # pragma: no cover - older tree without presets
        return ()
    return ("auto", *ORIENTATION_PRESETS)


def register(sub) -> None:
    from ..pipeline import ProcessConfig

    defaults = ProcessConfig()
    p = sub.add_parser(
        "process",
        help="orientations, joint angles, stance, trajectory of one trial or a cohort",
        description=(
            "Run load -> calibrate -> orient -> align -> kinematics -> gait -> displacement on "
            "jaxmocap-trial/1 files (CSV or Parquet with their JSON sidecars). One trial file: "
            "the results table, a JSON summary and PNG plots (TRIAL_results.* beside it, or "
            "--out). Several trials (files, folders, glob patterns, or a manifest CSV/JSON with "
            "a 'path' column and optional 'subject', 'sidecar', 'subject_record'): an output "
            "folder (--out, default cohort_results/) with per-trial results under trials/, "
            "cohort.csv and cohort.parquet (one row per trial), cohort_report.png, and "
            "done.json (finished trials are skipped on the next run unless --force). The exit "
            "code is 1 when any trial failed. Compiled code is cached on disk (JAXMOCAP_CACHE_DIR, "
            "default ~/.cache/jaxmocap/jax; --no-cache to disable)."
        ),
    )
    p.add_argument("paths", nargs="+", help="trial files, folders, glob patterns or manifests")
    p.add_argument(
        "--out",
        default=None,
        help=(
            "one trial: results table (default TRIAL_results.csv; an existing folder or a "
            "name ending in / writes inside it); a cohort: output folder (default "
            "cohort_results/). Never replaces an input file."
        ),
    )
    for opt, field, what in _CHOICES:
        vals = accepted_values(field)
        p.add_argument(
            opt,
            default=None,
            metavar="|".join(vals) if vals else None,
            help=f"{what} (default {getattr(defaults, field)!r})",
        )
    presets = orientation_presets()
    p.add_argument(
        "--orientation",
        default=None,
        metavar="|".join(presets) if presets else "NAME",
        help=f"orientation filter preset (default {defaults.orientation!r})",
    )
    p.add_argument("--standing-s", type=float, default=None, help="still standing at the start (s)")
    p.add_argument(
        "--no-mag", action="store_true", help="6-axis orientation (ignore magnetometers)"
    )
    p.add_argument(
        "--all-displacements",
        action="store_true",
        help="also run the foot-INS displacement methods not chosen (fused, zupt); the summary's "
        "displacement_methods gives every method's walked and net distance (about doubles "
        "the displacement stage)",
    )
    p.add_argument("--calibration", type=Path, nargs="*", default=(), help="sensor TOML records")
    p.add_argument(
        "--subject",
        type=Path,
        default=None,
        help="subject record of 'jaxmocap calibrate subject' (lengths, stance threshold)",
    )
    p.add_argument(
        "--mot", action="store_true", help="also write <out>.mot (OpenSim Rajagopal coordinates)"
    )
    p.add_argument(
        "--c3d", action="store_true", help="also write <out>.c3d (virtual markers, gait events)"
    )
    p.add_argument("--no-plots", action="store_true", help="no per-trial plots")
    p.add_argument("--force", action="store_true", help="reprocess finished trials of a cohort")
    p.add_argument(
        "--require",
        choices=("gait", "seven", "any"),
        default=None,
        help=(
            "sensors a trial needs: 'gait' (all seven or both feet; cohort default), 'seven', "
            "'any' (one-trial default)"
        ),
    )
    p.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (cohort)")
    p.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="set any ProcessConfig field by its dotted path, e.g. --set shoe.threshold=3e4, "
        "--set fused.sigma_chain_m=0.05, --set zupt.sigma_zupt=0.02, or with --orientation vqf "
        "--set orientation.tau_acc=2 (repeatable; checked before any work)",
    )
    p.add_argument(
        "--chunk-trials",
        type=int,
        default=16,
        metavar="N",
        help="cohort: trials of one length bucket processed together, their filters batched "
        "(memory grows with N: about 0.35 GB per 5-min seven-sensor trial; default 16; larger "
        "batches pay on a GPU)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help=(
            "Dask distributed scheduler (e.g. tcp://host:8786): a cohort's buckets run on its "
            "workers, which must see the inputs and --out at the same paths"
        ),
    )
    p.set_defaults(func=run)


def setup_compilation_cache(disabled: bool) -> str | None:
    """Turn JAX's persistent compilation cache on (every compilation kept, however quick):
    ``$JAXMOCAP_CACHE_DIR``, else a folder a host program already set, else
    ``$XDG_CACHE_HOME/jaxmocap/jax`` (``~/.cache/jaxmocap/jax``). Returns the folder."""
    import jax

    if disabled:
        return None
    env = os.environ.get("JAXMOCAP_CACHE_DIR")
    current = jax.config.jax_compilation_cache_dir
    if env:
        path = env
    elif current:
        path = current
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        path = str(Path(base) / "jaxmocap" / "jax")
    Path(path).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return path


def build_config(args: argparse.Namespace):
    """The :class:`ProcessConfig` of the options given (the others keep Python's defaults);
    a bad value raises ``ValueError`` from the config's own validation, before any work."""

    from ..pipeline import ProcessConfig

    kw = {f: getattr(args, f) for _, f, _ in _CHOICES if getattr(args, f) is not None}
    if args.standing_s is not None:
        kw["standing_s"] = args.standing_s
    if args.orientation is not None:
        kw["orientation"] = args.orientation
    if args.all_displacements:
        kw["all_displacements"] = True
    if args.no_mag:
        # applied to whichever filter "auto" picks for the trial (the smoother for one sensor)
        kw["use_mag"] = False
    cfg = ProcessConfig(**kw)
    for item in args.set or ():
        cfg = set_field(cfg, item)
    return cfg


def _parse_value(text: str):
    """A ``--set`` value: JSON (``3e4``, ``true``, ``"shoe"``, ``[0, 1]``) or else the raw
    text (``--set stance=shoe``)."""
    import json

    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def set_field(cfg, item: str):
    """``cfg`` with one field set from ``"dotted.path=value"`` (``--set``), rebuilt through
    each config's own constructor so that its validation runs (a bad choice is refused before
    any work). A string orientation preset (``--orientation vqf``) is expanded to its config
    when a field below it is set.

    Raises:
        ValueError: no ``=``, an unknown field (the known ones are listed), or a value of the
            wrong kind (e.g. text for a number), naming the option.
    """
    import dataclasses

    from ..orientation import orientation_preset

    path, eq, text = item.partition("=")
    if not eq or not path:
        raise ValueError(f"--set {item!r}: expected FIELD=VALUE, e.g. shoe.threshold=3e4")
    parts = path.split(".")
    value = _parse_value(text)

    def replace(obj, k: int):
        name = parts[k]
        if isinstance(obj, str) and k > 0 and parts[k - 1] == "orientation":
            if obj == "auto":
                raise ValueError(
                    f"--set {item}: the orientation is 'auto' (chosen per trial); pick a "
                    "preset first, e.g. --orientation vqf, to change its fields"
                )
            obj = orientation_preset(obj)
        if not dataclasses.is_dataclass(obj):
            raise ValueError(f"--set {item}: {'.'.join(parts[:k])} has no fields")
        names = [f.name for f in dataclasses.fields(obj)]
        if name not in names:
            raise ValueError(
                f"--set {item}: {type(obj).__name__} has no field {name!r}; its fields: "
                + ", ".join(names)
            )
        old = getattr(obj, name)
        if k + 1 < len(parts):
            new = replace(old, k + 1)
        else:
            new = value
            if isinstance(old, bool) and not isinstance(new, bool):
                raise ValueError(f"--set {item}: {path} is true or false, got {text!r}")
            if isinstance(old, (int, float)) and not isinstance(old, bool):
                if isinstance(new, bool) or not isinstance(new, (int, float)):
                    raise ValueError(f"--set {item}: {path} is a number, got {text!r}")
                new = float(new) if isinstance(old, float) else new
            elif hasattr(old, "shape") and isinstance(new, (int, float, list)):
                import numpy as np

                new = np.asarray(new, dtype=float)
                if new.shape != old.shape:
                    raise ValueError(
                        f"--set {item}: {path} has shape {tuple(old.shape)}, got {new.shape}"
                    )
        return dataclasses.replace(obj, **{name: new})

    return replace(cfg, 0)


def config_from_argv(argv: list[str]):
    """The :class:`ProcessConfig` that ``jaxmocap process ARGV`` would run."""
    sub = argparse.ArgumentParser().add_subparsers()
    register(sub)
    args = sub.choices["process"].parse_args(argv)
    return build_config(args)


def _calibrator(paths):
    if not paths:
        return None
    from ..calibrate import apply_calibration, read_record

    records = {}
    for path in paths:
        rec = read_record(path)
        records[rec.sensor_id if hasattr(rec, "sensor_id") else Path(path).stem] = rec
    return lambda trial: apply_calibration(trial, records)


def _is_single(paths: list[str]) -> bool:
    from .._cohort import _is_manifest

    if len(paths) != 1 or any(c in paths[0] for c in "*?["):
        return False
    p = Path(paths[0])
    return not p.is_dir() and not (p.is_file() and _is_manifest(p))


def run(args: argparse.Namespace) -> int:
    cfg = build_config(args)  # refuses an impossible choice before anything is read
    setup_compilation_cache(args.no_cache)
    if _is_single(args.paths):
        return _run_single(args, cfg)
    return _run_cohort(args, cfg)


def _run_single(args: argparse.Namespace, cfg) -> int:
    from .._cohort import (
        TrialSpec,
        _refuse_clash,
        check_trial,
        planned_outputs,
        read_spec,
        single_output_path,
        write_results_safe,
    )
    from ..pipeline import process

    trial_path = Path(args.paths[0])
    spec = TrialSpec(path=trial_path, name=trial_path.stem)
    out = single_output_path(trial_path, args.out)
    inputs = spec.inputs() if trial_path.exists() else ()
    _refuse_clash(planned_outputs(out, plots=not args.no_plots), inputs)
    trial, reader_warnings = read_spec(spec)
    for w in reader_warnings:
        print(f"warning: {w}", file=sys.stderr)
    check_trial(trial, cfg, require=args.require or "any")
    _refuse_inapplicable(args, trial, trial_path)
    prepare = _calibrator(args.calibration)
    if prepare is not None:
        trial = prepare(trial)
    if args.subject is not None:  # fitted segment lengths into the trial, threshold into cfg
        from ..calibrate._subject import apply_subject, read_subject_record

        trial, cfg = apply_subject(trial, cfg, read_subject_record(args.subject))
    result = process(trial, cfg, bucket=True)
    result = _with_named_warnings(result, reader_warnings, str(trial_path))
    for w in result.warnings[len(reader_warnings) :]:  # the reader's were printed above
        print(f"warning: {w}", file=sys.stderr)
    paths = write_results_safe(result, out, inputs=inputs, plots=not args.no_plots)
    if "trajectory_png" in paths:  # redrawn with the trial's reference paths, if it has any
        from .._plots import plot_trajectory, trajectory_references

        refs = trajectory_references(result, trial.reference)
        if refs:
            plot_trajectory(result, paths["trajectory_png"], references=refs)
    if args.mot or args.c3d:
        from .._exports import write_exchange_files

        paths.update(write_exchange_files(result, trial, out, mot=args.mot, c3d=args.c3d))
    print(
        json.dumps({"written": {k: str(v) for k, v in paths.items()}, **result.summary}, indent=2)
    )
    return 0


def _with_named_warnings(result, reader_warnings: list[str], source: str):
    """``result`` whose warnings (and summary's) are the reader's then the pipeline's, each
    naming the trial file (a pipeline note about the whole trial gets it as a prefix)."""
    import dataclasses

    from .._notes import named

    warnings = [*reader_warnings, *(named(w, source) for w in result.warnings)]
    summary = {**result.summary, "warnings": warnings}
    return dataclasses.replace(result, summary=summary, warnings=tuple(warnings))


# options that only the seven-sensor chain uses (a trial without all seven placements gives
# orientations, or per-foot ZUPT trajectories, and would silently ignore them)
_SEVEN_ONLY = (
    "displacement",
    "knee_zero",
    "long_axis",
    "heading_reference",
    "support",
    "foot_heading",
)


def _refuse_inapplicable(args: argparse.Namespace, trial, path: Path) -> None:
    """Refuse options given on the command line that this one trial's sensors cannot use."""
    from .._conventions import PLACEMENTS

    if set(PLACEMENTS) <= set(trial.sensors):
        return
    given = [f for f in _SEVEN_ONLY if getattr(args, f, None) is not None]
    if given:
        opts = ", ".join("--" + f.replace("_", "-") for f in given)
        raise ValueError(
            f"{path}: {opts} need all seven placements {list(PLACEMENTS)}; this trial has "
            f"{sorted(trial.sensors)} (a foot-only trial gives per-foot ZUPT trajectories, "
            "fewer sensors give orientations only)"
        )


def _run_cohort(args: argparse.Namespace, cfg) -> int:
    from .._cohort import process_cohort

    if getattr(args, "subject", None) is not None:
        raise ValueError(
            "--subject applies to one trial; for a cohort give each trial's record in the "
            "manifest's subject_record column"
        )

    def on_trial(row):
        if row["status"] == "failed":
            print(f"jaxmocap process: {row['trial']} failed: {row['reason']}", file=sys.stderr)

    out = Path(args.out) if args.out else Path("cohort_results")
    res = process_cohort(
        args.paths,
        cfg,
        out,
        force=args.force,
        plots=not args.no_plots,
        require=args.require or "gait",
        progress=not args.no_progress,
        prepare=_calibrator(args.calibration),
        on_trial=on_trial,
        fingerprint_extra={"calibration": [str(p) for p in args.calibration]},
        scheduler=args.scheduler,
        chunk_trials=args.chunk_trials,
    )
    info = {
        "out": str(res.out_dir),
        "trials": len(res.rows),
        "ok": sum(r["status"] == "ok" for r in res.rows),
        "failed": res.n_failed,
        "processed": res.n_processed,
        "resumed": res.n_resumed,
        "compilations": res.compilations,
        "compile_s": round(res.compile_s, 2),
        "cache_hits": res.cache_hits,
        "buckets": {str(k): v for k, v in sorted(res.buckets.items())},
        "wall_s": round(res.wall_s, 2),
        "written": {k: str(v) for k, v in res.paths.items()},
    }
    print(json.dumps(info, indent=2))
    return 0 if res.ok else 1
