"""Triaxial CSV reader: format, units and every validation rule (message, exit code 2, no traceback)."""

from __future__ import annotations

import numpy as np
import pytest

from dlsm.material.triaxial_data import COLUMNS, read_triaxial_csv

HEADER = ",".join(COLUMNS)


def _rows(tid: str, s3: float, n: int = 8, scale: float = 1.0) -> list[str]:
    e = np.linspace(0, 0.05, n)
    q = e / (1e-5 + 5e-4 * e)
    return [f"{tid},{s3:g},{scale * a:.6g},{b:.6g},{scale * 0.2 * a:.6g}" for a, b in zip(e, q)]


def _good(n: int = 8) -> list[str]:
    return ["# comment line", HEADER] + _rows("A", 300, n) + _rows("B", 900, n) + _rows("C", 1500, n)


def run_dlsm(argv, monkeypatch) -> int:
    from dlsm import cli

    monkeypatch.setattr(cli, "COMMANDS", {k: v for k, v in cli.COMMANDS.items() if k in ("fit", "predict")})
    return cli.main(argv)


def test_reads_good_file_with_comments(tmp_path):
    f = tmp_path / "ok.csv"
    f.write_text("\n".join(_good() + ["", "# trailing comment"]) + "\n")
    tests = read_triaxial_csv(f)
    assert [t.test_id for t in tests] == ["A", "B", "C"]
    assert [t.sigma3_kpa for t in tests] == [300, 900, 1500]
    assert tests[0].lines[0] == 3  # line numbers count comments


def test_percent_unit_and_column_order(tmp_path):
    f = tmp_path / "pct.csv"
    lines = ["eps_vol,test_id,q_kpa,eps_axial,sigma3_kpa"]
    for r in _rows("A", 300, scale=100) + _rows("B", 900, scale=100) + _rows("C", 1500, scale=100):
        t, s, e, q, v = r.split(",")
        lines.append(",".join([v, t, q, e, s]))
    f.write_text("\n".join(lines) + "\n")
    tests = read_triaxial_csv(f, strain_unit="percent")
    assert tests[0].eps_axial[-1] == pytest.approx(0.05)
    assert tests[0].eps_vol[-1] == pytest.approx(0.01)


def _edit(lines, i, col, val):
    f = lines[i].split(",")
    f[col] = val
    lines[i] = ",".join(f)
    return lines


BAD = {
    "missing column": (lambda L: [L[0], "test_id,sigma3_kpa,eps_axial,q_kpa"] + [",".join(r.split(",")[:4]) for r in L[2:]], 2, "missing column(s) eps_vol"),
    "unknown column": (lambda L: [L[0], HEADER + ",temp"] + [r + ",1" for r in L[2:]], 2, "unknown column(s) 'temp'"),
    "non-numeric": (lambda L: _edit(L, 5, 3, "abc"), 6, "column q_kpa: 'abc' is not a number"),
    "nan": (lambda L: _edit(L, 5, 4, "nan"), 6, "column eps_vol: 'nan' is not a finite number"),
    "inf": (lambda L: _edit(L, 4, 2, "inf"), 5, "column eps_axial: 'inf' is not a finite number"),
    "non-positive sigma3": (lambda L: _edit(L, 3, 1, "-300"), 4, "sigma3_kpa must be > 0"),
    "sigma3 varies": (lambda L: _edit(L, 6, 1, "330"), 7, "sigma3_kpa of test 'A' varies by more than 3 %"),
    "strain not increasing": (lambda L: _edit(L, 7, 2, "0.001"), 8, "eps_axial of test 'A' does not increase"),
    "too few points": (lambda L: L[:2] + L[2:5] + L[10:], 3, "test 'A' has 3 points; at least 6 are needed"),
    "two pressures": (lambda L: L[:18], None, "only 2 confining pressure(s) (300, 900 kPa)"),
    "wrong field count": (lambda L: L[:4] + [L[4] + ",7"] + L[5:], 5, "expected 5 comma-separated values, found 6"),
    "percent as fraction": (lambda L: _edit(L, 9, 2, "5.0"), 10, "strains must be fractions"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_one_line_error(case, tmp_path, monkeypatch, capsys):
    make, line, msg = BAD[case]
    f = tmp_path / "bad.csv"
    f.write_text("\n".join(make(_good())) + "\n")
    rc = run_dlsm(["fit", str(f)], monkeypatch)
    err = capsys.readouterr().err
    assert rc == 2
    assert "Traceback" not in err and err.count("\n") == 1
    where = f"{f}:{line}: " if line is not None else f"{f}: "
    assert where in err and msg in err, err


def test_unreadable_and_empty_files(tmp_path, monkeypatch, capsys):
    for target, msg in ((tmp_path / "nope.csv", "cannot read file"), (tmp_path, "cannot read file")):
        assert run_dlsm(["fit", str(target)], monkeypatch) == 2
        err = capsys.readouterr().err
        assert f"{target}: {msg}" in err and "Traceback" not in err
    f = tmp_path / "bin.csv"
    f.write_bytes(b"\xff\xfe\x00\x81garbage")
    assert run_dlsm(["fit", str(f)], monkeypatch) == 2
    assert "cannot read file" in capsys.readouterr().err
    f = tmp_path / "empty.csv"
    f.write_text("# only a comment\n")
    assert run_dlsm(["fit", str(f)], monkeypatch) == 2
    assert "no header line" in capsys.readouterr().err
    f.write_text(HEADER + "\n")
    assert run_dlsm(["fit", str(f)], monkeypatch) == 2
    assert f"{f}:1: no data rows" in capsys.readouterr().err
