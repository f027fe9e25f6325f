"""The top level holds what a user reaches for; rotations live in ``jaxmocap.rotations``."""

from __future__ import annotations

import warnings

import pytest

import jaxmocap as jm
import jaxmocap._rotations as impl
import jaxmocap.rotations as jr


def test_rotations_namespace_is_the_implementation():
    assert len(jr.__all__) >= 25
    for name in jr.__all__:
        assert getattr(jr, name) is getattr(impl, name), name
        assert callable(getattr(jr, name)), name


def test_top_level_lists_no_rotation_helper_and_stays_small():
    assert set(jm.__all__).isdisjoint(jr.__all__)
    assert "rotations" in jm.__all__ and "process" in jm.__all__
    assert len(jm.__all__) <= 40, sorted(jm.__all__)


def test_old_top_level_rotation_names_resolve_with_a_warning_that_says_where():
    with pytest.warns(FutureWarning, match=r"jaxmocap\.rotations\.quat_mul"):
        f = jm.quat_mul
    assert f is jr.quat_mul
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jm.process is not None  # a top-level name: no warning
    with pytest.raises(AttributeError, match="no attribute 'quat_mull'"):
        jm.quat_mull  # noqa: B018


def test_conventions_namespace_is_the_implementation():
    import jaxmocap._conventions as constants
    import jaxmocap.conventions as jc

    assert jm.conventions is jc
    assert {"PLACEMENTS", "SEGMENTS", "JOINTS", "GRAVITY_M_S2"} <= set(jc.__all__)
    for name in jc.__all__:
        assert getattr(jc, name) is getattr(constants, name), name
    public = {n for n in vars(constants) if n.isupper() and not n.startswith("_")}
    assert public == set(jc.__all__)


# Every private import from tests/ and benchmarks/, keyed by what it reaches: the module path
# down to its first private part (jaxmocap.sim._playback), or a public module whose private
# names it imports (jaxmocap.pipeline). Everything else uses the public API. A new private
# import fails here until it has a reason; an entry nothing imports any more fails too.
PRIVATE_IMPORTS = {
    "jaxmocap._atomic": "the library's one temp-file-and-rename writer; the benchmark harness "
    "writes results through it instead of a copy",
    "jaxmocap._bucket": "the cohort runner's bucketing (batch width, shared padding, bucketed "
    "orientations), tested and timed apart from process_cohort",
    "jaxmocap._cohort": "process_cohort's driver, monkeypatched to count the reads it makes",
    "jaxmocap._cohort_inputs": "the cohort's trial specs, reading one spec and the subject-record "
    "reader, tested apart from process_cohort",
    "jaxmocap._cohort_outputs": "one trial's cohort row and the output-clash error, tested apart "
    "from process_cohort",
    "jaxmocap._commands": "the command line's internals (argv to ProcessConfig, the demo's "
    "errors); its public face is the `jaxmocap` command",
    "jaxmocap._conventions": "the check that jaxmocap.conventions re-exports these constants",
    "jaxmocap._kinematics": "_atan2, the custom-JVP atan2 kept finite at the origin, tested "
    "as a kernel",
    "jaxmocap._notes": "the wording of the notes a Result carries, tested as text",
    "jaxmocap._plots": "the plots `jaxmocap process` writes, tested as functions",
    "jaxmocap._progress": "the commands' progress line on stderr; long benchmarks print the "
    "same line",
    "jaxmocap._rotations": "rotation kernels tested against each other (Hamilton product, "
    "Shepperd's method, elementary rotations), and the check that jaxmocap.rotations "
    "re-exports the implementation",
    "jaxmocap._skeleton": "the skeleton module's own tests reach its field list and "
    "plausibility table",
    "jaxmocap._trial_record": "the provenance record Result and subject records carry, "
    "tested on its own",
    "jaxmocap.calibrate._subject": "the subject fit's traced kernels (_traced, "
    "_strong_arrays, _scaled_skeleton), compared with the public fit",
    "jaxmocap.calibrate._subject_posterior": "the posterior's fast and exact batched "
    "log-densities and ensemble steps, compared with each other and timed",
    "jaxmocap.displacement._root": "the chain methods' time block and its start, tested "
    "equal to the whole-array methods (values and gradients)",
    "jaxmocap.displacement._smoother": "rts_gain and smooth_from, the RTS kernels of "
    "zupt_smooth, tested on their own",
    "jaxmocap.displacement._support": "the support scans the pipeline runs in time blocks, "
    "tested equal to the whole-array scans and compiled once for several trial lengths",
    "jaxmocap.displacement._zupt": "_solve_small, the closed-form small solve, tested equal "
    "to a general solve",
    "jaxmocap.gait._synthetic": "pace_foot, a foot signal of known pace: a fixture for the "
    "adaptive-stance tests and benchmark, not a gait model (jaxmocap.sim is)",
    "jaxmocap.io._trialfile": "_precision_issue, one check of the reader, tested alone",
    "jaxmocap.io.datasets._common": "the readers' gap-filling helpers, tested alone",
    "jaxmocap.io.serial._frame": "the row-wise CRC kernel and its table, tested against "
    "crc16_ccitt_false and timed",
    "jaxmocap.io.serial._journal": "the journal writer the recorder uses (read_journal is public)",
    "jaxmocap.io.serial._recorder": "the chunked port read, timed by the serial benchmark",
    "jaxmocap.orientation._alignment": "the alignment's private steps, tested alone",
    "jaxmocap.orientation._common": "quat_rotate_fast, tested equal to the rotations' quat_rotate",
    "jaxmocap.orientation._joint_axes": "the hinge and centre fits, tested alone",
    "jaxmocap.orientation._run": "the filter table and scans behind orientation.run, "
    "tested against the reference step",
    "jaxmocap.orientation._segment_alignment": "align_padded and walking_heading, process's "
    "alignment stage, compiled once per bucket",
    "jaxmocap.orientation._vqf_block": "VQF's block-rate scan, tested equal to the per-sample scan",
    "jaxmocap.orientation._vqf_fast": "VQF's batch-last scan kernels, tested equal to the "
    "reference step",
    "jaxmocap.orientation._vqf_ops": "VQF's shared scalar operations (sincos, atan, "
    "arcsin), tested against NumPy",
    "jaxmocap.orientation._walking_direction": "the stride frequency and its chirp DFT, "
    "tested alone",
    "jaxmocap.pipeline": "process's stage helpers (_stance, _orientation_config, "
    "_foot_heading_config), run alone by tests and benchmarks of one stage",
    "jaxmocap.sim._playback": "differentiate_qpos_mujoco, MuJoCo's own mj_differentiatePos: "
    "the reference the JAX differentiate_qpos is tested against",
    "jaxmocap.sim._sensors": "the error model's parts (mount perturbation, wobble, dipoles), "
    "tested one by one",
    "jaxmocap.sim._simulate": "simulate_cohort's worker pool, tested and timed",
}


def _private_imports() -> dict[str, list[str]]:
    """``{key: ["path:line", ...]}`` of every private ``jaxmocap`` import in tests/, benchmarks/."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]

    def key(module: str, name: str | None) -> str | None:
        parts = module.split(".")
        for i, p in enumerate(parts):
            if p.startswith("_"):
                return ".".join(parts[: i + 1])
        if name is not None and name.startswith("_"):
            folder = root.joinpath(*parts)
            is_module = (folder / f"{name}.py").exists() or (folder / name).is_dir()
            return f"{module}.{name}" if is_module else module
        return None

    found: dict[str, list[str]] = {}
    for folder in ("tests", "benchmarks"):
        for path in sorted((root / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    pairs = [(node.module, a.name) for a in node.names]
                elif isinstance(node, ast.Import):
                    pairs = [(a.name, None) for a in node.names]
                else:
                    continue
                for module, name in pairs:
                    if module.split(".")[0] != "jaxmocap":
                        continue
                    if (k := key(module, name)) is not None:
                        where = f"{path.relative_to(root)}:{node.lineno}"
                        if where not in found.setdefault(k, []):
                            found[k].append(where)
    return found


def test_private_imports_are_listed():
    found = _private_imports()
    unlisted = {k: v for k, v in found.items() if k not in PRIVATE_IMPORTS}
    assert not unlisted, (
        "private imports without a reason: use the public API, or add the module to "
        f"PRIVATE_IMPORTS with why: {unlisted}"
    )
    stale = sorted(set(PRIVATE_IMPORTS) - set(found))
    assert not stale, f"PRIVATE_IMPORTS names modules nothing imports any more: {stale}"
