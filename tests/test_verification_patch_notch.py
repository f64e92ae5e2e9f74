"""The patch and notch scenes end to end, and the implicit solver against the explicit one."""

import json

import numpy as np
import pytest

from verification.runner import run_scene


def test_patch_scene_passes_and_both_solvers_agree(tmp_path):
    ex = run_scene("patch", "test", data=None, options={}, solver="explicit", results=tmp_path)
    im = run_scene("patch", "test", data=None, options={}, solver="implicit", results=tmp_path / "im")
    assert ex.passed and im.passed
    # The implicit solve is exact; the explicit relaxation stops at an unbalanced-force ratio of
    # 1e-5, so the two apparent moduli differ by about that much (1e-3 leaves room for the
    # ratio-to-displacement error of a soft mode).
    assert im.metrics["E_app_pa"] == pytest.approx(ex.metrics["E_app_pa"], rel=1e-3)
    assert im.metrics["nu_app"] == pytest.approx(ex.metrics["nu_app"], rel=1e-3)
    # the node lattice carries uniform stress exactly at every n: each size within the limit
    # (the solve's tolerance), while the paper's lattice at the largest n is soft by its
    # boundary layer, about 0.45/n (2.3 % at n = 20): more than ten times the node lattice's
    lim = ex.tolerances["E_rel_error"].limit
    assert all(r["error"] <= lim for r in ex.convergence + im.convergence)
    assert ex.metrics["paper_lattice_E_rel_error"] > 10 * ex.metrics["E_rel_error"]
    assert im.metrics["paper_lattice_E_rel_error"] > 0.3 / ex.metrics["particles_across"]
    summary = json.loads((tmp_path / "patch" / "test" / "summary.json").read_text())
    assert summary["passed"] and set(summary["methods"]["dlsm"]) >= {"wall_s", "particles", "bonds", "steps"}


def test_patch_rejects_an_unstable_poisson_ratio(tmp_path):
    from dlsm.errors import InputError

    with pytest.raises(InputError, match="stable for nu <"):
        run_scene("patch", "test", data=None, options={"nu": 0.47}, solver="explicit", results=tmp_path)


def test_notch_dlsm_follows_fem_along_the_line(tmp_path):
    res = run_scene("notch", "test", data=None, options={}, solver="implicit", results=tmp_path)
    assert res.passed, res.metrics
    m = res.metrics
    # the stress concentration is there, in both: the root row (y = 80 mm - h/2) carries more
    # than the net section's nominal stress at its height. Statics of the plate right of the
    # section: the 1 MPa over the 100 mm height acts at y = 50 mm, 10 mm above the 80 mm net
    # section's centroid, so sigma_nom(y) = 1 MPa (100/80 + 100 * 10 * (y - 40) / (80^3 / 12))
    y = m["root_row_y_m"] * 1e3  # mm
    nominal = 1.0e6 * (100 / 80 + 100 * 10 * (y - 40) / (80**3 / 12))
    assert m["fem_sxx_root_pa"] > nominal and m["dlsm_sxx_root_pa"] > nominal
    rows = np.loadtxt(tmp_path / "notch" / "test" / "notch_line.csv", delimiter=",", skiprows=1)
    h = rows[0, 0]
    assert np.all(np.isfinite(rows)) and np.all(rows[:, 0] == h)
    # one row per node row from y = 0 to the root's surface point at 80 mm (the node lattice);
    # each read at its tributary centroid: h/4 inside the bottom face, the root at its surface
    assert rows.shape[0] == round(0.08 / h) + 1
    assert rows[0, 1] == pytest.approx(h / 4, rel=1e-9) and rows[-1, 1] == pytest.approx(0.08, rel=1e-12)
    # sigma_xx rises monotonically towards the notch in the FEM reference
    assert np.all(np.diff(rows[:, 3]) > 0)
