"""``jaxmocap process PATH...``: the whole chain on one trial, or on a cohort of trials.

One trial file: results beside it (``TRIAL_results.csv``, ``.json``, plots) or at ``--out``.
Several trials (files, folders, glob patterns, manifests): an output folder with per-trial
results, a cohort table and a cohort report (:func:`jaxmocap.process_cohort`). The options
are the fields of :class:`jaxmocap.pipeline.ProcessConfig`'s stage configs
(:class:`~jaxmocap.orientation.AlignmentConfig`, :class:`~jaxmocap.gait.StanceConfig`,
:class:`~jaxmocap.displacement.DisplacementConfig`); the choices offered are read from their
own validation at run time, so the command line and Python accept the same values, and a
combination that cannot work is refused before any trial is read (:func:`build_config`) or,
where it depends on the trial, before any filter runs.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import sys
from pathlib import Path

# stage-config choices offered as options: (option, (stage, field), what it chooses); the
# option's dest is its name (``--knee-zero`` -> ``args.knee_zero``)
_CHOICES = (
    ("--stance", ("stance", "method"), "zero-velocity stance detector"),
    ("--displacement", ("displacement", "method"), "pelvis trajectory method"),
    ("--alignment", ("alignment", "method"), "sensor-to-segment alignment"),
    ("--knee-zero", ("displacement", "knee_zero"), "standing knee flexion"),
    ("--long-axis", ("alignment", "long_axis"), "thigh/shank long axes (functional alignment)"),
    ("--heading-reference", ("alignment", "heading_reference"), "body heading at standing"),
    ("--foot-heading", ("displacement", "foot_heading"), "heading of the fused method's foot INS"),
    ("--support", ("displacement", "support"), "which foot anchors the chain"),
)

# ``--set`` paths of the flat ProcessConfig of earlier versions, still accepted
_SET_ALIASES = {
    "stance": "stance.method",
    "displacement": "displacement.method",
    "alignment": "alignment.method",
    "shoe": "stance.shoe",
    "paper": "stance.paper",
    "adaptive": "stance.adaptive",
    "all_displacements": "displacement.all_methods",
    "support": "displacement.support",
    "knee_zero": "displacement.knee_zero",
    "flat_ground": "displacement.flat_ground",
    "foot_heading": "displacement.foot_heading",
    "zupt": "displacement.zupt",
    "fused": "displacement.fused",
    "tie_headings": "alignment.tie_headings",
    "heading_reference": "alignment.heading_reference",
    "long_axis": "alignment.long_axis",
    "standing_s": "alignment.standing_s",
}


def _dest(option: str) -> str:
    return option.lstrip("-").replace("-", "_")


def _stage_class(stage: str) -> type:
    from ..pipeline import _STAGES

    return _STAGES[stage]


@functools.cache
def accepted_values(stage: str, field: str) -> tuple[str, ...]:
    """The values a stage config accepts for a string choice ``field``, read from its own
    validation error (so a value added there appears here without a change)."""
    try:
        _stage_class(stage)(**{field: "\x00not-a-choice"})
    except ValueError as err:
        head = str(err).split("got")[0]
        return tuple(dict.fromkeys(re.findall(r"'([^'\x00]+)'", head)))
    return ()  # pragma: no cover - the field accepts anything


def _filter_names() -> dict[str, type]:
    """``--orientation`` names of the causal filters (``madgwick``, ``mahony``, ``vqf``):
    their config class with its default gains."""
    from ..orientation import FILTERS

    return {t.__name__.removesuffix("Config").lower(): t for t in FILTERS}


def orientation_presets() -> tuple[str, ...]:
    """Names for ``--orientation``: ``auto``, the presets of
    :data:`jaxmocap.orientation.ORIENTATION_PRESETS` and the filters' own names."""
    from ..orientation import ORIENTATION_PRESETS

    return tuple(dict.fromkeys(("auto", *ORIENTATION_PRESETS, *_filter_names())))


def add_config_options(p: argparse.ArgumentParser, *, skip: tuple[str, ...] = ()) -> None:
    """The :class:`ProcessConfig` options (``skip``: dests a command defines itself)."""
    from ..pipeline import ProcessConfig

    defaults = ProcessConfig()
    parser = p

    class _Only:  # adds the options whose dest is not in ``skip``
        @staticmethod
        def add_argument(opt, *a, **kw):
            if _dest(opt) not in skip:
                parser.add_argument(opt, *a, **kw)

    p = _Only()  # type: ignore[assignment]
    for opt, (stage, field), what in _CHOICES:
        vals = accepted_values(stage, field)
        p.add_argument(
            opt,
            default=None,
            metavar="|".join(vals) if vals else None,
            help=f"{what} (default {getattr(getattr(defaults, stage), field)!r}; "
            f"ProcessConfig.{stage}.{field})",
        )
    p.add_argument(
        "--orientation",
        default=None,
        metavar="|".join(orientation_presets()),
        help=f"orientation filter: a preset or a filter with its default gains (default "
        f"{defaults.orientation!r}: the offline smoother for one sensor, vqf otherwise); "
        "'smoother' is the offline whole-trial smoother",
    )
    p.add_argument(
        "--gain",
        action="append",
        metavar="NAME=VALUE",
        help="a gain of the --orientation filter, e.g. --orientation vqf --gain tau_acc=2 "
        "(repeatable; the same as --set orientation.NAME=VALUE)",
    )
    p.add_argument(
        "--no-mag", action="store_true", help="6-axis orientation (ignore magnetometers)"
    )
    p.add_argument(
        "--standing-s",
        type=float,
        default=None,
        help=f"still standing at the start (s; default {defaults.alignment.standing_s:g})",
    )
    p.add_argument(
        "--tie-headings",
        action="store_true",
        help="remove slow heading drift of each segment relative to the pelvis (seven sensors)",
    )
    p.add_argument(
        "--stance-threshold",
        type=float,
        default=None,
        metavar="X",
        help="threshold of the stance detector: SHOE's gamma with --stance shoe (default "
        f"{float(defaults.stance.shoe.threshold):g}), the fraction between the stance and "
        "swing classes with --stance adaptive (0..1, default "
        f"{float(defaults.stance.adaptive.threshold_frac):g})",
    )
    p.add_argument(
        "--zupt-smoother",
        action="store_true",
        help="foot-only trials: the offline Rauch-Tung-Striebel smoothed foot trajectories "
        "instead of the causal ZUPT filter's (DisplacementConfig.zupt.smoother)",
    )
    p.add_argument(
        "--smooth",
        action="store_true",
        help="seven-sensor trials, one at a time: refine the pelvis and ankle trajectories "
        "with the whole-trial smoother after the forward methods "
        "(DisplacementConfig.smoother; offline, tens of seconds per walk)",
    )
    p.add_argument(
        "--no-flat-ground",
        action="store_true",
        help="the chain does not anchor on a level floor (stairs, slopes)",
    )
    p.add_argument(
        "--all-displacements",
        action="store_true",
        help="also run the foot-INS displacement methods not chosen (fused, zupt); the summary's "
        "displacement_methods gives every method's walked and net distance (about doubles "
        "the displacement stage)",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="set any ProcessConfig field by its dotted path, e.g. --set "
        "stance.shoe.threshold=3e4, --set displacement.fused.sigma_chain_m=0.05, --set "
        "displacement.zupt.sigma_zupt=0.02, or with --orientation vqf --set "
        "orientation.tau_acc=2 (repeatable; checked before any work)",
    )


def register(sub) -> None:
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
            "default ~/.cache/jaxmocap/jax; --no-cache to disable). Options that cannot work "
            "together, or with a trial's sensors, are refused before any filter runs."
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
    add_config_options(p)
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


def _orientation_choice(name: str):
    """``--orientation NAME``: a preset name (kept as a name: :class:`ProcessConfig` expands
    it per trial) or a filter's config with its default gains."""
    from ..orientation import ORIENTATION_PRESETS

    if name == "auto" or name in ORIENTATION_PRESETS:
        return name
    filters = _filter_names()
    if name in filters:
        return filters[name]()
    raise ValueError(f"--orientation: one of {', '.join(orientation_presets())}; got {name!r}")


def build_config(args: argparse.Namespace):
    """The :class:`ProcessConfig` of the options given (the others keep Python's defaults).

    Every option sets a field of a stage config, built through that config's own
    constructor, so a bad value is refused by its validation; then combinations that cannot
    work are refused (:func:`_refuse_combinations`). All before any trial is read.

    Raises:
        ValueError: naming the option.
    """
    import dataclasses

    from ..pipeline import _STAGES, ProcessConfig

    def given(dest: str, default=None):
        return getattr(args, dest, default)

    stages: dict[str, dict] = {stage: {} for stage in _STAGES}
    for opt, (stage, field), _ in _CHOICES:
        if given(_dest(opt)) is not None:
            stages[stage][field] = given(_dest(opt))
    if given("standing_s") is not None:
        stages["alignment"]["standing_s"] = float(args.standing_s)
    if given("tie_headings", False):
        stages["alignment"]["tie_headings"] = True
    if given("all_displacements", False):
        stages["displacement"]["all_methods"] = True
    if given("no_flat_ground", False):
        stages["displacement"]["flat_ground"] = False
    top: dict = {}
    if given("orientation") is not None:
        top["orientation"] = _orientation_choice(args.orientation)
    if given("no_mag", False):
        # applied to whichever filter "auto" picks for the trial (the smoother for one sensor)
        top["use_mag"] = False
    built = {}
    for stage, kw in stages.items():
        try:
            built[stage] = _STAGES[stage](**kw)
        except ValueError as err:
            opts = [o for o, (st, f), _ in _CHOICES if st == stage and f in kw]
            raise ValueError(f"{'/'.join(opts) or stage}: {err}") from None
    cfg = ProcessConfig(**top, **built)
    if given("smooth", False):  # before --set, which may reach its fields
        from ..displacement import TrialSmootherConfig

        cfg = dataclasses.replace(
            cfg, displacement=dataclasses.replace(cfg.displacement, smoother=TrialSmootherConfig())
        )
    for gain in given("gain") or ():
        cfg = set_field(cfg, "orientation." + gain, option="--gain")
    for item in given("set") or ():
        cfg = set_field(cfg, item)
    if given("zupt_smoother", False):
        zupt = dataclasses.replace(cfg.displacement.zupt, smoother=True)
        cfg = dataclasses.replace(
            cfg, displacement=dataclasses.replace(cfg.displacement, zupt=zupt)
        )
    if given("stance_threshold") is not None:
        cfg = _with_stance_threshold(cfg, float(args.stance_threshold))
    _refuse_combinations(args, cfg)
    return cfg


def _with_stance_threshold(cfg, x: float):
    """``cfg`` with ``--stance-threshold X`` in its stance detector's own threshold."""
    import equinox as eqx

    method = cfg.stance.method
    if method == "shoe":
        if not x > 0:
            raise ValueError(f"--stance-threshold: SHOE's gamma is > 0, got {x:g}")
        return eqx.tree_at(lambda c: c.stance.shoe.threshold, cfg, x)
    if method == "adaptive":
        if not 0.0 < x < 1.0:
            raise ValueError(
                f"--stance-threshold: with --stance adaptive it is the fraction between the "
                f"stance and swing classes, in (0, 1); got {x:g}"
            )
        return eqx.tree_at(lambda c: c.stance.adaptive.threshold_frac, cfg, x)
    if method == "paper":
        raise ValueError(
            "--stance-threshold: the 'paper' detector has two thresholds; set them with "
            "--set stance.paper.enter=X --set stance.paper.leave=Y (leave >= enter, m/s^2)"
        )
    raise ValueError(f"--stance-threshold: --stance {method} has no threshold")


def _refuse_combinations(args: argparse.Namespace, cfg) -> None:
    """Refuse options given that the rest of the configuration would silently ignore."""
    d, al = cfg.displacement, cfg.alignment
    given = lambda dest: getattr(args, dest, None) is not None  # noqa: E731
    if given("foot_heading") and d.method != "fused" and not d.all_methods:
        raise ValueError(
            f"--foot-heading sets the heading of the fused method's foot INS; the displacement "
            f"method is {d.method!r}: add --displacement fused or --all-displacements"
        )
    if d.foot_heading == "magnetometer" and not cfg.use_mag:
        raise ValueError("--foot-heading magnetometer needs the magnetometers that --no-mag drops")
    for dest in ("long_axis", "heading_reference"):
        if given(dest) and al.method in ("standing", "sidecar", "none"):
            raise ValueError(
                f"--{dest.replace('_', '-')} applies to the functional alignment; --alignment "
                f"{al.method} does not use it (give --alignment functional)"
            )
    if given("stance_threshold") and given("subject"):
        raise ValueError(
            "--stance-threshold and --subject both set the stance threshold (the record's is "
            "the fitted one): give one of them"
        )


def _parse_value(text: str):
    """A ``--set`` value: JSON (``3e4``, ``true``, ``"shoe"``, ``[0, 1]``) or else the raw
    text (``--set stance.method=shoe``)."""
    import json

    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _set_path(path: str) -> str:
    """A ``--set`` path with the flat ProcessConfig names of earlier versions (``shoe.threshold``,
    ``stance=shoe``, ``knee_zero``) spelled as the stage configs' (``stance.shoe.threshold``,
    ``stance.method``, ``displacement.knee_zero``)."""
    head, dot, rest = path.partition(".")
    if head in ("stance", "displacement", "alignment"):
        return _SET_ALIASES[head] if not dot else path
    if head in _SET_ALIASES:
        return _SET_ALIASES[head] + dot + rest
    return path


def set_field(cfg, item: str, *, option: str = "--set"):
    """``cfg`` with one field set from ``"dotted.path=value"`` (``--set``), rebuilt through
    each config's own constructor so that its validation runs (a bad choice is refused before
    any work). A string orientation preset (``--orientation vqf``) is expanded to its config
    when a field below it is set. The flat paths of earlier versions are accepted
    (:func:`_set_path`).

    Raises:
        ValueError: no ``=``, an unknown field (the known ones are listed), or a value of the
            wrong kind (e.g. text for a number), naming the option.
    """
    import dataclasses

    from ..orientation import orientation_preset

    path, eq, text = item.partition("=")
    if not eq or not path:
        raise ValueError(f"{option} {item!r}: expected FIELD=VALUE, e.g. stance.shoe.threshold=3e4")
    path = _set_path(path)
    parts = path.split(".")
    value = _parse_value(text)

    def replace(obj, k: int):
        name = parts[k]
        if isinstance(obj, str) and k > 0 and parts[k - 1] == "orientation":
            if obj == "auto":
                raise ValueError(
                    f"{option} {item}: the orientation is 'auto' (chosen per trial); pick a "
                    "filter first, e.g. --orientation vqf, to change its fields"
                )
            obj = orientation_preset(obj)
        if not dataclasses.is_dataclass(obj):
            raise ValueError(f"{option} {item}: {'.'.join(parts[:k])} has no fields")
        names = [f.name for f in dataclasses.fields(obj)]
        if name not in names:
            raise ValueError(
                f"{option} {item}: {type(obj).__name__} has no field {name!r}; its fields: "
                + ", ".join(names)
            )
        old = getattr(obj, name)
        if k + 1 < len(parts):
            new = replace(old, k + 1)
        else:
            new = value
            if isinstance(old, bool) and not isinstance(new, bool):
                raise ValueError(f"{option} {item}: {path} is true or false, got {text!r}")
            if isinstance(old, (int, float)) and not isinstance(old, bool):
                if isinstance(new, bool) or not isinstance(new, (int, float)):
                    raise ValueError(f"{option} {item}: {path} is a number, got {text!r}")
                new = float(new) if isinstance(old, float) else new
            elif hasattr(old, "shape") and isinstance(new, (int, float, list)):
                import numpy as np

                new = np.asarray(new, dtype=float)
                if new.shape != old.shape:
                    raise ValueError(
                        f"{option} {item}: {path} has shape {tuple(old.shape)}, got {new.shape}"
                    )
        try:
            return dataclasses.replace(obj, **{name: new})
        except ValueError as err:
            raise ValueError(f"{option} {item}: {err}") from None

    return replace(cfg, 0)


def config_argv(args: argparse.Namespace) -> list[str]:
    """The :func:`add_config_options` options given in ``args``, as command-line words
    (for a record's provenance)."""
    out: list[str] = []
    for opt, _, _ in _CHOICES:
        v = getattr(args, _dest(opt), None)
        if v is not None:
            out += [opt, str(v)]
    for opt in ("--orientation", "--standing-s", "--stance-threshold"):
        v = getattr(args, _dest(opt), None)
        if v is not None:
            out += [opt, str(v)]
    for opt in ("--no-mag", "--tie-headings", "--zupt-smoother", "--smooth", "--no-flat-ground"):
        if getattr(args, _dest(opt), False):
            out.append(opt)
    if getattr(args, "all_displacements", False):
        out.append("--all-displacements")
    for opt in ("--gain", "--set"):
        for v in getattr(args, _dest(opt), None) or ():
            out += [opt, v]
    return out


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
    from .._cohort_inputs import is_manifest

    if len(paths) != 1 or any(c in paths[0] for c in "*?["):
        return False
    p = Path(paths[0])
    return not p.is_dir() and not (p.is_file() and is_manifest(p))


def run(args: argparse.Namespace) -> int:
    cfg = build_config(args)  # refuses an impossible choice before anything is read
    setup_compilation_cache(args.no_cache)
    if _is_single(args.paths):
        return _run_single(args, cfg)
    return _run_cohort(args, cfg)


def _run_single(args: argparse.Namespace, cfg) -> int:
    from .._cohort_inputs import TrialSpec, check_trial, read_spec
    from .._cohort_outputs import (
        planned_outputs,
        refuse_clash,
        single_output_path,
        write_results_safe,
    )
    from ..pipeline import process

    trial_path = Path(args.paths[0])
    spec = TrialSpec(path=trial_path, name=trial_path.stem)
    out = single_output_path(trial_path, args.out)
    inputs = spec.inputs() if trial_path.exists() else ()
    refuse_clash(planned_outputs(out, plots=not args.no_plots), inputs)
    subject = None
    if args.subject is not None:  # read and checked before the trial
        from ..calibrate import read_subject_record

        subject = read_subject_record(args.subject)
        _refuse_subject_stance(args, subject)
    trial, reader_warnings = read_spec(spec)
    for w in reader_warnings:
        print(f"warning: {w}", file=sys.stderr)
    check_trial(trial, cfg, require=args.require or "any")
    _refuse_inapplicable(args, trial, trial_path, cfg)
    prepare = _calibrator(args.calibration)
    if prepare is not None:
        trial = prepare(trial)
    if subject is not None:  # fitted segment lengths into the trial, threshold into cfg
        from ..calibrate import apply_subject

        trial, cfg = apply_subject(trial, cfg, subject)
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
# orientations, or per-foot ZUPT trajectories, and would silently ignore them): values, flags
_SEVEN_ONLY = (
    "displacement",
    "knee_zero",
    "long_axis",
    "heading_reference",
    "support",
    "foot_heading",
)
_SEVEN_ONLY_FLAGS = ("tie_headings", "no_flat_ground", "all_displacements", "smooth")


def _refuse_inapplicable(args: argparse.Namespace, trial, path: Path, cfg=None) -> None:
    """Refuse options given on the command line that this one trial's sensors cannot use
    (before any filter runs; ``cfg`` is :func:`build_config`'s)."""
    from .._conventions import PLACEMENTS

    have = set(trial.sensors)
    seven = set(PLACEMENTS) <= have
    feet = [f for f in ("foot_l", "foot_r") if f in have]
    if not seven:
        given = [f for f in _SEVEN_ONLY if getattr(args, f, None) is not None]
        given += [f for f in _SEVEN_ONLY_FLAGS if getattr(args, f, False)]
        if given:
            opts = ", ".join("--" + f.replace("_", "-") for f in given)
            raise ValueError(
                f"{path}: {opts} need all seven placements {list(PLACEMENTS)}; this trial has "
                f"{sorted(have)} (a foot-only trial gives per-foot ZUPT trajectories, "
                "fewer sensors give orientations only)"
            )
    if getattr(args, "zupt_smoother", False) and (seven or not feet):
        has = "all seven placements (their zupt method is causal)" if seven else "no foot sensor"
        raise ValueError(
            f"{path}: --zupt-smoother smooths the ZUPT trajectories of a foot-only trial; this "
            f"trial has {has}"
        )
    if cfg is None:
        return
    stance_opts = [o for o in ("stance", "stance_threshold") if getattr(args, o, None) is not None]
    if stance_opts and not feet and cfg.stance.method != "reference":
        opts = ", ".join("--" + f.replace("_", "-") for f in stance_opts)
        raise ValueError(f"{path}: {opts} need foot sensors (foot_l, foot_r); this trial has none")
    if seven and cfg.alignment.method == "auto":
        given = [o for o in ("long_axis", "heading_reference") if getattr(args, o, None)]
        if given:
            from ..orientation._trial_orientation import orientation_inputs

            mag = orientation_inputs(trial, cfg.orientation, cfg.use_mag, tuple(PLACEMENTS))[3]
            if mag is not None:  # auto is the standing alignment here (AlignmentConfig)
                opt = "--" + given[0].replace("_", "-")
                raise ValueError(
                    f"{path}: {opt} applies to the functional alignment; with magnetometers "
                    "the 'auto' alignment of this trial is 'standing': add --alignment "
                    "functional (or --no-mag)"
                )


def _refuse_subject_stance(args: argparse.Namespace, record) -> None:
    """Refuse a ``--stance`` that the subject record's detector would replace."""
    detector = record.stance["detector"]
    if getattr(args, "stance", None) is not None and args.stance != detector:
        raise ValueError(
            f"--stance {args.stance} with --subject {args.subject}: the record's stance "
            f"threshold was fitted for the {detector!r} detector, which it sets; drop --stance "
            f"or give --stance {detector}"
        )


def _run_cohort(args: argparse.Namespace, cfg) -> int:
    from .._cohort import process_cohort

    if getattr(args, "subject", None) is not None:
        raise ValueError(
            "--subject applies to one trial; for a cohort give each trial's record in the "
            "manifest's subject_record column"
        )
    if getattr(args, "smooth", False):
        raise ValueError(
            "--smooth applies to one trial (the whole-trial smoother compiles once per trial "
            "length); process the trials one by one, or without --smooth"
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
