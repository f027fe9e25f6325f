"""Progress on long work (issue 16 item 8): bars on ``demo``, ``simulate`` and the benchmarks,
shown only on a terminal and never with ``--no-progress``, so captured output stays clean."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxmocap._progress import progress
from jaxmocap.cli import build_parser

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_only_on_a_terminal_and_not_with_no_progress(monkeypatch, capsys):
    with progress(3, "demo") as bar:  # stderr captured: not a terminal
        assert not bar.shown
        bar.stage("simulating")
        bar.update()
        bar.write("a line")
    out, err = capsys.readouterr()
    assert out == "a line\n" and err == ""

    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    with progress(2, "demo", enabled=False) as bar:
        assert not bar.shown
        bar.update()
    assert tty.getvalue() == ""
    with progress(2, "demo", unit="walk") as bar:
        assert bar.shown
        bar.stage("processing")
        bar.update(2)
    assert "demo" in tty.getvalue() and "processing" in tty.getvalue()


@pytest.mark.parametrize("command", ["demo", "simulate"])
def test_commands_accept_no_progress(command):
    args = build_parser().parse_args([command, "--no-progress"])
    assert args.no_progress is True
    assert build_parser().parse_args([command]).no_progress is False


def test_simulate_output_clean_and_same_walk_as_simulate_walk(tmp_path, capsys):
    """``jaxmocap simulate`` (run stage by stage for its bar) writes the walk that
    ``jaxmocap.sim.simulate_walk`` gives; under capture, stdout is its JSON and stderr empty,
    with or without ``--no-progress``."""
    pytest.importorskip("mujoco")
    from jaxmocap import default_skeleton
    from jaxmocap.cli import main
    from jaxmocap.io import read_trial
    from jaxmocap.sim import simulate_walk, straight

    base = (
        "simulate --length-m 2 --height-m 1.6 --noise ideal --sampling-rate-hz 50 --seed 1".split()
    )
    for extra in ([], ["--no-progress"]):
        out = tmp_path / f"w{len(extra)}.parquet"
        assert main([*base, "--out", str(out), *extra]) == 0
        stdout, stderr = capsys.readouterr()
        assert stderr == ""
        assert json.loads(stdout)["out"] == str(out)
    got = read_trial(out)
    want = simulate_walk(
        default_skeleton(1.6),
        None,
        straight(2.0),
        "ideal",
        50.0,
        1,
        subject={"id": "sim-0", "height_m": 1.6},
    )
    np.testing.assert_array_equal(np.asarray(got.time_s), np.asarray(want.time_s))
    for p in want.placements:
        np.testing.assert_allclose(
            np.asarray(got.sensors[p].acc), np.asarray(want.sensors[p].acc), rtol=0, atol=1e-12
        )
    assert got.meta["route"] == json.loads(json.dumps(want.meta["route"]))


def test_benchmarks_take_no_progress(tmp_path, monkeypatch, capsys):
    """The three long benchmarks accept --no-progress (their help lists it)."""
    monkeypatch.syspath_prepend(str(BENCH))
    import bench_real_walks

    src = BENCH / "results" / "bench_real_walks.json"
    if src.exists():  # the markdown-only path: parses the option, writes the .md
        (tmp_path / "r.json").write_text(src.read_text())
        assert (
            bench_real_walks.main(
                ["--markdown-only", "--no-progress", "--out", str(tmp_path / "r")]
            )
            == 0
        )
        assert (tmp_path / "r.md").is_file()
    for name in ("bench_real_walks", "bench_cohort", "bench_displacement_sim"):
        mod = __import__(name)
        monkeypatch.setattr(sys, "argv", [name, "--help"])
        with pytest.raises(SystemExit) as e:
            mod.main() if name == "bench_displacement_sim" else mod.main(["--help"])
        assert e.value.code == 0
        assert "--no-progress" in capsys.readouterr().out, name
