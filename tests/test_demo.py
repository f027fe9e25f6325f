"""``jaxmocap demo`` as a recipe (issue 16, item 2): the commands it writes redo its rows.

One short demo (a 10 m straight walk at 50 Hz, units calibrated from simulated sessions);
then every command of ``commands.sh`` runs through the ``jaxmocap`` entry point in this
process (the last one, ``jaxmocap demo --compare``, exits 0 only when every recomputed
number equals the printed one to 1e-6), and the rows are compared here as well.
"""

from __future__ import annotations

import json
import shlex

import pytest

pytest.importorskip("jaxmocap.sim")


@pytest.mark.slow
def test_demo_writes_records_and_commands_that_reproduce_its_rows(tmp_path, capsys):
    from jaxmocap._commands.demo import reproduced_errors
    from jaxmocap.calibrate import read_record
    from jaxmocap.cli import main

    out = tmp_path / "demo"
    argv = ["demo", "--length-m", "10", "--sampling-rate-hz", "50", "--walks", "straight"]
    assert main([*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr().out

    records = sorted((out / "calibration").glob("*.toml"))
    assert [p.stem for p in records] == sorted(
        ["pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r"]
    )
    assert read_record(records[0]).sensor_id == records[0].stem
    lines = [ln for ln in (out / "commands.sh").read_text().splitlines() if ln.startswith("jax")]
    assert "\n".join(lines) in printed  # the printed recipe is the written one
    assert "\n".join(lines) in (out / "REPRODUCE.md").read_text()
    report = json.loads((out / "demo_errors.json").read_text())
    methods = list(report["straight"])
    assert len(lines) == len(methods) + 1 and "fk" in methods and "fused" in methods
    for line in lines[:-1]:
        argv = shlex.split(line)
        assert argv[:2] == ["jaxmocap", "process"] and "--calibration" in argv
        assert main(argv[1:]) == 0, line
    assert shlex.split(lines[-1])[1:3] == ["demo", "--compare"]
    assert main(shlex.split(lines[-1])[1:]) == 0

    again = reproduced_errors(out)
    for m, row in report["straight"].items():
        for k, v in row.items():
            assert again["straight"][m][k] == pytest.approx(v, rel=1e-9, abs=1e-9), (m, k)
