"""The fitter on real measured curves it was not tuned on (Karlsruhe fine sand, CC BY 4.0).

Data: Wichtmann & Triantafyllidis (2016), via the 4TU Sand Triaxial Test Database (Wang 2026);
see the header of tests/data/measured_karlsruhe_fine_sand.csv for source and conversions. The same
readings as a laboratory export (other headers, percent strains, the measured seating loads, and
introduced logger jitter, listed in its header): tests/data/measured_karlsruhe_lab_export.csv.
"""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from dlsm.material.calibration import fit_dc, model_q
from dlsm.material.triaxial_data import read_triaxial_csv

DATA = Path(__file__).parent / "data" / "measured_karlsruhe_fine_sand.csv"


def _q_misfit_to_peak(params, test, eps0):
    """RMS of (model - data) q up to the measured peak, over the peak q (independent of the
    fitter's own quality figure, so the test checks the curves, not the fitter's bookkeeping)."""
    ip = int(np.argmax(test.q_kpa))
    eps, q = test.eps_axial[: ip + 1], test.q_kpa[: ip + 1]
    qm = model_q(params, test.sigma3_kpa, eps, eps0)
    return float(np.sqrt(np.mean((qm - q) ** 2)) / q[ip])


def test_measured_sand_q_curves_followed_to_peak():
    tests = read_triaxial_csv(DATA)
    assert len({t.sigma3_kpa for t in tests}) == 5
    fit = fit_dc(tests, source=str(DATA))
    p = fit.params
    # physical sanity: a fine sand has c ~ 0 and phi in the 30-40 deg range; 0 < Rf < 1
    assert 0.0 <= p.c_kpa < 30.0 and 30.0 < p.phi_deg < 42.0 and 0.0 < p.Rf < 1.0
    misfit = [_q_misfit_to_peak(p, t, tf.eps0) for t, tf in zip(tests, fit.tests)]
    # The acceptance bar for measured curves: the hyperbola is a model, not the data, so a
    # few per cent misfit is the model's own error; 10 % on average and 15 % for the worst test.
    assert np.mean(misfit) <= 0.10, misfit
    assert max(misfit) <= 0.15, misfit
    # the fitter's reported quality agrees with the independent recomputation
    np.testing.assert_allclose([t.q_rms_rel for t in fit.tests], misfit, rtol=0.05, atol=1e-3)


# -- the same measurements as a laboratory export: other headers, percent strains, logger jitter ----
LAB = Path(__file__).parent / "data" / "measured_karlsruhe_lab_export.csv"
LAB_COLUMNS = {"test_id": "Test", "sigma3_kpa": "Eff. cell pressure (kPa)", "eps_axial": "Axial strain (%)",
               "q_kpa": "Deviator stress (kPa)", "eps_vol": "Volumetric strain (%)"}
LAB_OPTIONS = ["--strain-unit", "percent", "--columns", ",".join(f"{k}={v}" for k, v in LAB_COLUMNS.items())]


def _introduced_lines(path: Path) -> list[int]:
    """The jitter rows the file's header lists as introduced ("#   line N: ...")."""
    return [int(m.group(1)) for m in re.finditer(r"^#   line (\d+): ", path.read_text(), re.M)]


def test_lab_export_reads_as_the_measured_file():
    said: list[str] = []
    lab = read_triaxial_csv(LAB, strain_unit="percent", columns=LAB_COLUMNS, warn=said.append)
    ref = read_triaxial_csv(DATA)
    introduced = _introduced_lines(LAB)
    assert len(introduced) == 7
    # exactly the introduced rows are dropped, with one warning line per test that had some
    assert sorted(int(x) for t in lab for x in t.dropped_lines) == introduced
    assert len(said) == sum(t.dropped_lines.size > 0 for t in lab) == 4
    for t, w in zip([t for t in lab if t.dropped_lines.size], said):
        assert w.startswith(f"{LAB}: test {t.test_id!r}: dropped {t.dropped_lines.size} reading(s)")
    for a, b in zip(lab, ref):
        assert (a.test_id, a.sigma3_kpa, a.eps_axial.size) == (b.test_id, b.sigma3_kpa, b.eps_axial.size)
        assert np.array_equal(a.q_kpa, b.q_kpa)  # q as measured: the seating load is kept
        # percent / 100 against the stored fraction: one rounding apart
        np.testing.assert_allclose(a.eps_axial, b.eps_axial, rtol=1e-15, atol=1e-18)
        np.testing.assert_allclose(a.eps_vol, b.eps_vol, rtol=1e-15, atol=1e-18)


def _fit_json(path: Path, options: list[str], monkeypatch, capsys) -> tuple[dict, str]:
    from dlsm import cli

    monkeypatch.setattr(cli, "COMMANDS", {k: v for k, v in cli.COMMANDS.items() if k == "fit"})
    assert cli.main(["fit", str(path), "--json"] + options) == 0
    cap = capsys.readouterr()
    return json.loads(cap.out), cap.err


def test_fit_on_jittery_file_equals_fit_on_cleaned_copy(tmp_path, monkeypatch, capsys):
    introduced = set(_introduced_lines(LAB))
    cleaned = tmp_path / "cleaned.csv"
    lines = LAB.read_text().splitlines()
    cleaned.write_text("\n".join(l for i, l in enumerate(lines, start=1) if i not in introduced) + "\n")
    jit, err = _fit_json(LAB, LAB_OPTIONS, monkeypatch, capsys)
    ref, ref_err = _fit_json(cleaned, LAB_OPTIONS, monkeypatch, capsys)
    warns = err.splitlines()
    assert len(warns) == 4 and all(w.startswith("dlsm fit: warning: ") for w in warns) and ref_err == ""
    # The reader hands the fitter the cleaned copy's arrays, and the fit is deterministic: equal to
    # the last digits (1e-12 leaves room for a BLAS summing in another order, not for one reading
    # more or less, which moves K, n, G by ~1e-3 on these curves).
    keys = ("c_kpa", "phi_deg", "K", "n", "Rf", "G", "F", "D")
    for k in keys:
        assert jit[k] == pytest.approx(ref[k], rel=1e-12, abs=0), k
    assert [t["n_used"] for t in jit["tests"]] == [t["n_used"] for t in ref["tests"]]
    # and the same as the project-format file: its strains differ by one rounding (1e-16), and
    # least_squares stops at ftol 1e-12 on the cost, which fixes parameters to ~sqrt(1e-12) = 1e-6
    proj, _ = _fit_json(DATA, [], monkeypatch, capsys)
    for k in keys:
        assert jit[k] == pytest.approx(proj[k], rel=1e-5), k


def test_verification_data_is_read_with_the_reader_options(tmp_path, monkeypatch, capsys):
    """``python -m verification run triaxial --data LAB --strain-unit percent --columns ...``
    reads the lab export as dlsm fit does (the scene's fit sees the measured file's tests); the
    options are part of the run's record; reading options without --data are refused."""
    from verification import runner
    from verification.scenes import triaxial as tx

    class Read(Exception):
        pass

    seen = {}

    def spy(path, **kw):  # the real reader, then stop the scene before its solves
        seen["tests"] = read_triaxial_csv(path, **kw)
        seen["kw"] = kw
        raise Read

    monkeypatch.setattr(tx, "read_triaxial_csv", spy)
    monkeypatch.setattr("dlsm.warmup.compile_kernels", lambda: 0.0)
    argv = ["run", "triaxial", "--level", "test", "--results", str(tmp_path), "--data", str(LAB), *LAB_OPTIONS]
    with pytest.raises(Read):
        runner.main(argv)
    assert seen["kw"]["columns"] == LAB_COLUMNS and seen["kw"]["strain_unit"] == "percent"
    ref = read_triaxial_csv(DATA)
    assert [(t.test_id, t.eps_axial.size) for t in seen["tests"]] == [(t.test_id, t.eps_axial.size) for t in ref]
    record = json.loads((tmp_path / "triaxial" / "test" / "checkpoints" / "run.json").read_text())
    assert record["options"]["reader"]["columns"] == LAB_COLUMNS
    capsys.readouterr()
    assert runner.main(["run", "triaxial", "--level", "test", "--strain-unit", "percent"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "give --data too" in err
