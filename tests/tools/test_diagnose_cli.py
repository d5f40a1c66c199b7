"""``hricell diagnose`` in table mode: the CSV contract (malformed files exit 2 with
``file:line:column``), the report files, --write-effects, and the Franka Panda log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from configs import CONFIGS_DIR
from diagnosis.generate import Case, effects_of, load_arm, make_moves, simulate
from diagnosis.table import TableError, read_table, write_table
from tools.cli import main

from ..conftest import SHARED_DATA

ROBOT = CONFIGS_DIR / "robots" / "lrmate200ib_table1_dh.toml"


def _csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _good(tmp_path: Path, name: str) -> Path:
    t = np.arange(0.0, 1.0, 0.01)
    rows = "\n".join(f"{x:.3f},{np.sin(x):.6f},{np.cos(x):.6f}" for x in t)
    return _csv(tmp_path / name, "t_s,q1_rad,q2_rad\n" + rows + "\n")


@pytest.mark.parametrize(
    ("text", "where", "what"),
    [
        ("time,q1_rad\n0,1\n", ":1:1:", "first column must be 't_s'"),
        ("t_s,q1_rad,q2_rad\n0,1,2\n0.1,1,abc\n", ":3:3:", "not a number: 'abc'"),
        ("t_s,q1_rad\n0,1\n0.1\n", ":3:2:", "1 fields, the header has 2"),
        ("t_s,q1_rad\n0,1\n0,1\n", ":3:1:", "does not increase"),
        ("t_s,q1_rad,q3_rad\n0,1,2\n", ":1:1:", "missing q2_rad"),
        ("t_s,q1_rad\n0,nan\n", ":2:2:", "not a finite number"),
        ("t_s,q1_rad\n0,1\n0.1,1e308\n", ":3:2:", "1e308 is out of range for a position"),
    ],
)
def test_malformed_table_exits_2_with_file_line_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, where: str, what: str
) -> None:
    bad = _csv(tmp_path / "bad.csv", text)
    with pytest.raises(TableError):
        read_table(bad)
    code = main(
        [
            "diagnose",
            "--expected",
            str(_good(tmp_path, "e.csv")),
            "--measured",
            str(bad),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert f"{bad}{where}" in err and what in err, err


def test_extra_columns_are_ignored_with_a_warning(tmp_path: Path) -> None:
    p = _csv(
        tmp_path / "m.csv",
        "t_s,q1_rad,torque_nm,x_m\n" + "\n".join(f"{i * 0.01},{i},{i},{i}" for i in range(20)),
    )
    t = read_table(p)
    assert t.names == ["q1_rad", "x_m"]
    assert any(":1:3: column 'torque_nm'" in w for w in t.warnings)


def test_table_mode_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    arm = load_arm()
    case = Case("cli", 31, {"servo_lag": 0.03})
    rng = np.random.default_rng(case.seed)
    rec = simulate(arm, make_moves(arm, rng, 15.0), *effects_of(case, arm.dof), 15.0, rng)
    write_table(tmp_path / "expected.csv", rec.t_exp, rec.names, rec.q_exp)
    extra = np.column_stack([rec.q_meas, np.zeros(len(rec.t_meas))])
    write_table(tmp_path / "measured.csv", rec.t_meas, [*rec.names, "temp_c"], extra)
    out = tmp_path / "report"
    code = main(
        [
            "diagnose",
            "--expected",
            str(tmp_path / "expected.csv"),
            "--measured",
            str(tmp_path / "measured.csv"),
            "--robot",
            str(ROBOT),
            "--out",
            str(out),
            "--write-effects",
            str(tmp_path / "effects.toml"),
        ]
    )
    captured = capsys.readouterr()
    assert code == 1  # mismatch
    assert "servo_lag:" in captured.out and "held-out error" in captured.out
    assert "temp_c" in captured.err
    report = json.loads((out / "diagnosis.json").read_text())
    assert report["verdict"] == "mismatch"
    (f,) = report["findings"]
    assert f["effect"] == "servo_lag"
    for key in (
        "channels",
        "where",
        "parameters",
        "parameter_ci",
        "rms_before",
        "rms_after",
        "heldout_rms_before",
        "heldout_rms_after",
        "noise_floor_rms",
        "evidence",
    ):
        assert key in f
    html = (out / "diagnosis.html").read_text()
    assert "<svg" in html and "residual vs velocity" in html
    assert "servo_lag_s = 0.0" in (tmp_path / "effects.toml").read_text()


def test_franka_panda_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = SHARED_DATA / "franka_panda_ident_traj1"
    if not folder.is_dir():
        pytest.skip(f"real data folder {folder} is absent (it sits beside the repository)")
    out = tmp_path / "franka"
    code = main(
        [
            "diagnose",
            "--franka-log",
            str(folder),
            "--robot",
            str(CONFIGS_DIR / "robots" / "franka_panda.toml"),
            "--out",
            str(out),
        ]
    )
    text = capsys.readouterr().out
    report = json.loads((out / "diagnosis.json").read_text())
    assert report["findings"], text
    first = report["findings"][0]
    assert first["heldout_rms_after"] < 0.5 * first["heldout_rms_before"]
    assert (out / "expected.csv").is_file() and (out / "measured.csv").is_file()
    assert "held-out error" in text
    # The fit leaves the log several times its noise floor: the channels it does not
    # explain are named, each with its own figures, and the exit code says so.
    left = report["unexplained"]
    assert code == 3 and report["verdict"] == "mismatch, partly explained", text
    assert left and all(u["heldout_rms"] > 1.2 * u["noise_floor_rms"] for u in left)
    assert all(f"unexplained: {u['channel']}:" in text for u in left)
    assert report["units"] == {f"q{i}_rad": "rad" for i in range(1, 8)}


def test_an_out_that_is_a_file_is_refused_and_left_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "report.txt"
    out.write_text("the user's own file")
    e, m = _good(tmp_path, "e.csv"), _good(tmp_path, "m.csv")
    code = main(["diagnose", "--expected", str(e), "--measured", str(m), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"--out {out}: exists and is not a folder" in err[0]
    assert out.read_text() == "the user's own file"
