"""Triaxial CSV reader: format, units and every validation rule (message, exit code 2, no traceback)."""

from __future__ import annotations

import numpy as np
import pytest

from dlsm.errors import InputError
from dlsm.material.triaxial_data import COLUMNS, parse_column_map, read_triaxial_csv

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


# -- measurement jitter in eps_axial ------------------------------------------------------------
def _with_back_steps(lines: list[str], steps: dict[int, float]) -> list[str]:
    """After line index i (0-based in ``lines``), a repeat of that reading with eps_axial lowered by
    steps[i] (a logger's jitter); returns the new lines."""
    out = []
    for i, line in enumerate(lines):
        out.append(line)
        if i in steps:
            f = line.split(",")
            f[2] = repr(float(f[2]) - steps[i])
            out.append(",".join(f))
    return out


def test_jitter_back_steps_are_dropped_with_one_warning_per_test(tmp_path):
    clean = _good(12)
    # test A (lines 3-14): a 1e-6 back-step and a repeated strain; test B: one back-step of 9.2e-6
    jittery = _with_back_steps(clean, {4: 1e-6, 9: 0.0, 17: 9.2e-6})
    f, g = tmp_path / "jitter.csv", tmp_path / "clean.csv"
    f.write_text("\n".join(jittery) + "\n")
    g.write_text("\n".join(clean) + "\n")
    said: list[str] = []
    tests = read_triaxial_csv(f, warn=said.append)
    ref = read_triaxial_csv(g, warn=said.append)  # no jitter: no warning
    assert len(said) == 2, said
    assert said[0].startswith(f"{f}: test 'A': dropped 2 reading(s)") and "line(s) 6, 12" in said[0]
    assert said[1].startswith(f"{f}: test 'B': dropped 1 reading(s)") and "line(s) 21" in said[1]
    assert all("\n" not in s for s in said)
    for t, r in zip(tests, ref):
        assert np.array_equal(t.eps_axial, r.eps_axial) and np.array_equal(t.q_kpa, r.q_kpa)
        assert np.array_equal(t.eps_vol, r.eps_vol)
        assert np.all(np.diff(t.eps_axial) > 0)
    assert [list(t.dropped_lines) for t in tests] == [[6, 12], [21], []]


def test_back_step_above_the_tolerance_is_unloading_and_refused(tmp_path):
    f = tmp_path / "unload.csv"
    f.write_text("\n".join(_with_back_steps(_good(12), {6: 2e-5})) + "\n")
    with pytest.raises(InputError, match=rf"^{f}:8: eps_axial of test 'A' does not increase .*unloading"):
        read_triaxial_csv(f)
    # the tolerance is the user's: a larger one takes the same step as jitter, 0 refuses even a repeat
    assert [t.dropped_lines.size for t in read_triaxial_csv(f, strain_jitter=3e-5, warn=lambda m: None)] == [1, 0, 0]
    f.write_text("\n".join(_with_back_steps(_good(12), {6: 0.0})) + "\n")
    with pytest.raises(InputError, match=rf"^{f}:8: eps_axial of test 'A' does not increase"):
        read_triaxial_csv(f, strain_jitter=0.0)


@pytest.mark.parametrize("tol", [-1e-6, 2e-3, float("nan"), float("inf")])
def test_strain_jitter_out_of_range_is_refused(tol, tmp_path):
    f = tmp_path / "ok.csv"
    f.write_text("\n".join(_good()) + "\n")
    with pytest.raises(InputError, match="--strain-jitter must be a strain fraction in"):
        read_triaxial_csv(f, strain_jitter=tol)


def test_jitter_that_leaves_too_few_points_says_so(tmp_path):
    f = tmp_path / "few.csv"
    # six readings and a repeat: six points remain, enough
    f.write_text("\n".join(_with_back_steps(_good(6), {3: 0.0})) + "\n")
    assert read_triaxial_csv(f, warn=lambda m: None)[0].eps_axial.size == 6
    # five readings and a repeat: six rows, five points
    good = _good(6)
    f.write_text("\n".join(good[:2] + _with_back_steps(good[2:7], {2: 0.0}) + good[8:]) + "\n")
    with pytest.raises(InputError, match=rf"^{f}:3: test 'A' has 5 points after dropping 1 jitter reading"):
        read_triaxial_csv(f, warn=lambda m: None)


def test_fit_cli_warns_on_stderr_and_fits(tmp_path, monkeypatch, capsys):
    f = tmp_path / "jitter.csv"
    f.write_text("\n".join(_with_back_steps(_good(12), {4: 1e-6, 9: 0.0, 17: 9.2e-6})) + "\n")
    assert run_dlsm(["fit", str(f)], monkeypatch) == 0
    cap = capsys.readouterr()
    warns = cap.err.splitlines()
    assert len(warns) == 2 and all(w.startswith(f"dlsm fit: warning: {f}: test '") for w in warns), cap.err
    assert "Traceback" not in cap.err and "Duncan-Chang parameters" in cap.out


# -- other headers (--columns), units, q offset ---------------------------------------------------
LAB = "Test,Time (min),Cell (kPa),\"Axial strain, %\",q,Vol. strain (%)"
LAB_MAP = 'test_id=Test,sigma3_kpa=Cell (kPa),eps_axial="Axial strain, %",q_kpa=q,eps_vol=Vol. strain (%)'


def _lab(n: int = 8) -> list[str]:
    """The good data in a lab layout: other names, another order, an extra column, percent strains."""
    out = ["# exported by a logger", LAB]
    for r in _rows("A", 300, n, scale=100) + _rows("B", 900, n, scale=100) + _rows("C", 1500, n, scale=100):
        t, s, e, q, v = r.split(",")
        out.append(",".join([t, "0.5", s, e, q, v]))
    return out


def test_parse_column_map():
    assert parse_column_map(LAB_MAP) == {"test_id": "Test", "sigma3_kpa": "Cell (kPa)", "eps_axial": "Axial strain, %",
                                         "q_kpa": "q", "eps_vol": "Vol. strain (%)"}
    assert parse_column_map(' eps_axial = Axial strain (%) , q_kpa=q,') == {"eps_axial": "Axial strain (%)", "q_kpa": "q"}
    for bad, msg in (("eps=x", "'eps' is not a column name"), ("q_kpa", "is not NAME=HEADER"),
                     ("q_kpa=", "empty header for q_kpa"), ('q_kpa="q', "unclosed quote"),
                     ('q_kpa="q"x', "expected ','"), ("q_kpa=a,q_kpa=b", "q_kpa is mapped twice")):
        with pytest.raises(InputError, match=msg):
            parse_column_map(bad)


def test_columns_map_lab_headers_with_percent_strains(tmp_path):
    f, g = tmp_path / "lab.csv", tmp_path / "ok.csv"
    f.write_text("\n".join(_lab()) + "\n")
    g.write_text("\n".join(_good()) + "\n")
    tests = read_triaxial_csv(f, strain_unit="percent", columns=parse_column_map(LAB_MAP))
    ref = read_triaxial_csv(g)
    assert [t.test_id for t in tests] == ["A", "B", "C"]
    for t, r in zip(tests, ref):
        # the file's strains are the fractions times 100, each printed to 6 digits: 1e-6 relative
        np.testing.assert_allclose(t.eps_axial, r.eps_axial, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(t.eps_vol, r.eps_vol, rtol=1e-6, atol=1e-12)
        assert np.array_equal(t.q_kpa, r.q_kpa) and t.sigma3_kpa == r.sigma3_kpa
        assert t.lines[0] == r.lines[0]  # one comment line and the header in both


def test_columns_errors_are_one_line_and_name_the_header(tmp_path, monkeypatch, capsys):
    f = tmp_path / "lab.csv"
    f.write_text("\n".join(_lab()) + "\n")
    cases = [
        (LAB_MAP.replace("q_kpa=q", "q_kpa=Deviator (kPa)"), f"{f}:2: no column 'Deviator (kPa)' for q_kpa named in --columns"),
        ("eps_axial=Axial strain (%)", f"{f}:2: no column 'Axial strain (%)' for eps_axial named in --columns"),
        (LAB_MAP.replace("Test", "q"), "--columns: header 'q' is given to test_id and q_kpa"),
        ("strain=q", "--columns: 'strain' is not a column name"),
    ]
    for mapping, msg in cases:
        assert run_dlsm(["fit", str(f), "--strain-unit", "percent", "--columns", mapping], monkeypatch) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1 and "Traceback" not in err, err
    # a name the mapping leaves out keeps its own header, and its absence is said so
    assert run_dlsm(["fit", str(f), "--columns", "eps_axial=\"Axial strain, %\""], monkeypatch) == 2
    err = capsys.readouterr().err
    assert f"{f}:2: no column 'test_id' for test_id (not mapped by --columns)" in err
    # a bad value names the file's header and the project's name
    lines = _lab()
    lines[5] = lines[5].replace(lines[5].split(",")[4], "n/a")
    f.write_text("\n".join(lines) + "\n")
    assert run_dlsm(["fit", str(f), "--strain-unit", "percent", "--columns", LAB_MAP], monkeypatch) == 2
    assert f"{f}:6: column 'q' (q_kpa): 'n/a' is not a number" in capsys.readouterr().err


def test_columns_option_repeated_and_fit_runs(tmp_path, monkeypatch, capsys):
    f = tmp_path / "lab.csv"
    f.write_text("\n".join(_lab()) + "\n")
    halves = LAB_MAP.split(",q_kpa")
    argv = ["fit", str(f), "--strain-unit", "percent", "--json", "--columns", halves[0], "--columns", "q_kpa" + halves[1]]
    assert run_dlsm(argv, monkeypatch) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    assert [t["test_id"] for t in d["tests"]] == ["A", "B", "C"]
    assert run_dlsm(["fit", str(f), "--columns", "q_kpa=q", "--columns", "q_kpa=Test"], monkeypatch) == 2
    assert "--columns: q_kpa is mapped twice" in capsys.readouterr().err


def test_q_zero_first_subtracts_each_tests_first_reading(tmp_path):
    lines = _good()
    for i in range(2, len(lines)):  # a load cell left at +7.5 kPa
        f = lines[i].split(",")
        f[3] = repr(float(f[3]) + 7.5)
        lines[i] = ",".join(f)
    f = tmp_path / "shifted.csv"
    f.write_text("\n".join(lines) + "\n")
    kept = read_triaxial_csv(f)
    zeroed = read_triaxial_csv(f, q_zero="first")
    for k, z in zip(kept, zeroed):
        assert k.q_kpa[0] == pytest.approx(7.5) and z.q_kpa[0] == 0.0
        np.testing.assert_allclose(z.q_kpa, k.q_kpa - 7.5, rtol=0, atol=1e-12)
    with pytest.raises(InputError, match="--q-zero must be 'keep' or 'first'"):
        read_triaxial_csv(f, q_zero="min")
