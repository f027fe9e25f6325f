"""``jaxmocap calibrate subject WALK...``: a subject's leg lengths and stance threshold from
calibration walks of known length, written as ``calibration/subjects/<id>.toml``."""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import shlex
import sys
from pathlib import Path

# process options that mean nothing to the subject fit (it fits the threshold that
# --stance-threshold would set, and reads its own fk and zupt distances)
_NOT_FOR_THE_FIT = (
    "stance",
    "stance_threshold",
    "displacement",
    "foot_heading",
    "all_displacements",
    "zupt_smoother",
)


def register(sub) -> None:
    from .process import add_config_options

    p = sub.add_parser(
        "calibrate",
        help="calibrate a subject from walks of known length (leg lengths, stance threshold)",
        description="Calibration fits that produce records other commands apply.",
    )
    kinds = p.add_subparsers(dest="calibrate_kind", metavar="KIND")
    s = kinds.add_parser(
        "subject",
        help="fit thigh/shank lengths and the stance threshold from straight walks",
        description=(
            "Runs the pipeline on each walk (seven sensors) and fits, with Levenberg-Marquardt "
            "(optimistix), the thigh and shank scales of the anthropometric prior and the "
            "stance detector's threshold so that the forward-kinematics and ZUPT distances "
            "match the known route length. A straight walk fixes only a combination of thigh "
            "and shank: the record says which parameters the walks identified. Apply it with "
            "'jaxmocap process TRIAL --subject RECORD.toml'."
        ),
    )
    s.add_argument("walks", nargs="+", type=Path, help="calibration walk trial files")
    s.add_argument("--route", choices=("straight",), default="straight")
    s.add_argument(
        "--length-m",
        type=float,
        nargs="+",
        required=True,
        help="straight-line length walked (m): one for all walks, or one per walk",
    )
    s.add_argument("--height-m", type=float, default=None, help="measured height (prior)")
    s.add_argument("--id", dest="subject_id", required=True, help="subject id")
    s.add_argument(
        "--out",
        type=Path,
        default=None,
        help="record path (default calibration/subjects/<id>.toml)",
    )
    s.add_argument(
        "--stance",
        choices=("adaptive", "shoe"),
        default="adaptive",
        help="stance detector whose threshold is fitted (as process --stance)",
    )
    s.add_argument(
        "--distance-sd-frac",
        type=float,
        default=None,
        help="sd of one walk's distance residual, fraction of its length (default 0.02)",
    )
    s.add_argument(
        "--fk-error-model",
        type=Path,
        default=None,
        help="fk distance error model (TOML of calibrate.write_fk_error_model, e.g. "
        "calibration/fk_distance_error.toml): the fk distance's likelihood is its Student-t "
        "instead of the zero-mean Gaussian of --distance-sd-frac",
    )
    s.add_argument("--calibration", type=Path, nargs="*", default=(), help="sensor TOML records")
    s.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")
    # how each walk is processed before the fit: the process command's options that the fit
    # reads (the stance detector is --stance above; the fit's own distances are fk and zupt)
    add_config_options(s, skip=_NOT_FOR_THE_FIT)
    s.set_defaults(func=run_subject)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _command_line(args: argparse.Namespace) -> list[str]:
    cmd = ["jaxmocap", "calibrate", "subject", *map(str, args.walks), "--route", args.route]
    cmd += ["--length-m", *map(str, args.length_m), "--id", args.subject_id]
    if args.height_m is not None:
        cmd += ["--height-m", str(args.height_m)]
    from .process import config_argv

    return cmd + ["--stance", args.stance, *config_argv(args)]


def run_subject(args: argparse.Namespace) -> int:
    from .._cohort_inputs import TrialSpec, read_spec
    from .._cohort_outputs import refuse_clash
    from ..calibrate import _subject as subj
    from ..calibrate import subject_record, write_subject_record
    from ..pipeline import bucket_length, process
    from .process import _calibrator, build_config, setup_compilation_cache

    # the walks' process options (--stance is the fit's detector), refused before any work
    pcfg = build_config(args)
    lengths = list(args.length_m)
    if len(lengths) == 1:
        lengths = lengths * len(args.walks)
    if len(lengths) != len(args.walks):
        raise ValueError(
            f"--length-m: one value or one per walk; got {len(lengths)} for {len(args.walks)} walks"
        )
    out = args.out or Path("calibration") / "subjects" / f"{args.subject_id}.toml"
    specs = [TrialSpec(path=w, name=w.stem) for w in args.walks]
    inputs = [p for s in specs for p in (s.inputs() if s.path.exists() else (s.path,))]
    inputs += [Path(c) for c in args.calibration]
    if args.fk_error_model is not None:
        inputs.append(args.fk_error_model)
    refuse_clash([out], inputs)  # never overwrite an input
    cfg_kw = {} if args.distance_sd_frac is None else {"distance_sd_frac": args.distance_sd_frac}
    fit_cfg = subj.SubjectFitConfig(stance=args.stance, **cfg_kw)
    fk_model = None
    if args.fk_error_model is not None:
        from ..calibrate import read_fk_error_model

        fk_model = read_fk_error_model(args.fk_error_model)  # checked before any work
        fit_cfg = fk_model.config(fit_cfg)
    setup_compilation_cache(args.no_cache)
    prepare = _calibrator(args.calibration)
    trials, tables = [], []
    for spec, length in zip(specs, lengths):
        trial, warnings = read_spec(spec)
        for w in warnings:
            print(f"warning: {spec.path}: {w}", file=sys.stderr)
        if prepare is not None:
            trial = prepare(trial)
        trials.append(trial)
        tables.append(
            {
                "path": str(spec.path),
                "sha256": _sha256(spec.path),
                "route": args.route,
                "length_m": float(length),
            }
            | {"inputs_sha256": {str(p): _sha256(p) for p in spec.inputs() if p != spec.path}}
        )
    # walks padded to one length bucket: one compilation of the fit per bucket
    n_max = bucket_length(max(t.n_samples for t in trials))
    walks = []
    for trial, length in zip(trials, lengths):
        res = process(trial, pcfg)
        for w in res.warnings:
            print(f"warning: {w}", file=sys.stderr)
        walks.append(subj.prepare_walk(trial, length, pcfg, result=res, pad_to=n_max))
    base = None
    if args.height_m is None:
        base = subj._trial_skeleton(trials[0])
    prior = subj.subject_prior(fit_cfg, height_m=args.height_m, skeleton=base)
    fit = subj.fit_subject(walks, prior, fit_cfg)
    record = subject_record(
        fit,
        fit_cfg,
        prior,
        subject_id=args.subject_id,
        walks=tables,
        height_m=args.height_m,
        command=shlex.join(_command_line(args)),
    )
    if fk_model is not None:
        prov = dict(record.provenance)
        prov["fk_error_model"] = {
            "path": str(args.fk_error_model),
            "sha256": _sha256(args.fk_error_model),
            "bias_frac": fk_model.bias_frac,
            "sd_frac": fk_model.sd_frac,
        } | ({} if fk_model.df is None else {"df": fk_model.df})  # TOML has no null
        record = dataclasses.replace(record, provenance=prov)
    path = write_subject_record(out, record)
    est = record.estimates
    info = {
        "written": str(path),
        "result": record.fit["result"],
        "thigh_plus_shank_m": est["thigh_plus_shank_m"]["value"],
        "thigh_plus_shank_sd_m": est["thigh_plus_shank_m"]["std_err"],
        "stance": record.stance,
        "identified": record.identifiability["note"],
        "walks": [
            {k: w[k] for k in ("path", "length_m", "fk_distance_prior_m", "fk_distance_fit_m")}
            for w in record.walks
        ],
    }
    print(json.dumps(info, indent=2))
    if not record.fit["successful"]:
        print(
            f"warning: the fit did not converge ({record.fit['result']}); record written",
            file=sys.stderr,
        )
    return 0
