"""dam-settlement at level "test": DLSM staged DC construction against the staged DC FEM.

The lattice runs the implicit solver here (16 s against 45 s explicit for the same answer, 3.2 %
against 3.8 %); the explicit staged construction is tested on the layered column
(test_engine_conditions, test_implicit) and runs in the verification suite."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from verification.runner import run_scene  # noqa: E402
from dlsm.geometry.scenes import dam_settlement  # noqa: E402
from verification.scenes import dam_settlement as scene  # noqa: E402


def _rows_xy(out, tag: str) -> np.ndarray:
    """(x, y) of the DLSM rows on the vertical lines, as the run sampled the FEM there."""
    with open(out / f"dam_{tag}_profiles.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if r["line"] != "horizontal_1"]
    return np.array([[float(r["x_m"]), float(r["y_m"])] for r in rows])


def test_dam_settlement_test_level(tmp_path):
    res = run_scene("dam-settlement", "test", data=None, options={}, solver="implicit", results=tmp_path)
    # the contract's metrics within the scene's tolerances (each with its physical reason)
    for name, ok in res.checks.items():
        assert ok, f"{name} = {res.metrics.get(name)} > {res.tolerances[name].limit}"
    assert res.passed and res.metrics["dlsm_converged"]
    m = res.metrics
    out = tmp_path / "dam-settlement" / "test"
    # The FEM references' own discretisation error at the test mesh (3 m): P1 displacements
    # converge at second order, so from the 4.5 m mesh at the same points (Richardson) the
    # 3 m peak is off by |w_3 - w_4.5| / ((4.5/3)^2 - 1)
    mesh, coarse = scene.FEM_MESH["test"][-1], 4.5
    fem_err = {}
    for tag, elastic, w in (("le", True, m["le_fem_settlement_max_m"]), ("dc", False, m["fem_settlement_max_m"])):
        w_coarse = float(np.max(-scene.fem_at(scene.fem_run(coarse, elastic), _rows_xy(out, tag), 1)))
        fem_err[tag] = abs(w - w_coarse) / ((coarse / mesh) ** 2 - 1) / w
    # The linear-elastic twin isolates the lattice. The node lattice's column is the FEM's
    # (foundation nodes on y = 0, whole cubes exact); what it gets wrong is first order in h at
    # its cut slopes and at each layer's temporary top, bounded by h/H at the peak (measured 2.2 %
    # at h/H = 5 %, 1.2 % at 3.3 %), plus the FEM's own error.
    h, H = scene.PARTICLES["test"][-1], dam_settlement(mesh_size_m=coarse).meta["height_m"]
    assert m["le_settlement_max_rel_error"] <= h / H + fem_err["le"]
    # the DC comparison: within the lattice's first-order bound plus the reference's own error
    # (at the test level the P1 FEM's error, about 1 %, is larger than the node lattice's)
    assert m["settlement_max_rel_error"] <= h / H + fem_err["dc"]
    # the DC dam is at most as stiff as its initial modulus at the largest confinement the
    # dam can hold, sigma3 <= rho g H, with the largest Poisson ratio allowed (the cap): its
    # constrained modulus M = E (1 - nu) / ((1 + nu)(1 - 2 nu)) is at most M_max, and its peak
    # settlement at least the twin's (E_LE, NU_LE) in the ratio of the moduli
    p = scene.MATERIAL
    E_max = p.K * p.pa_kpa * 1e3 * (scene.RHO * scene.G * H / 1e3 / p.pa_kpa) ** p.n
    nu = scene.DC_SETTINGS.nu_cap
    M_max = E_max * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    M_le = scene.E_LE_PA * (1 - scene.NU_LE) / ((1 + scene.NU_LE) * (1 - 2 * scene.NU_LE))
    assert m["fem_settlement_max_m"] >= m["le_fem_settlement_max_m"] * M_le / M_max
    assert (out / "summary.json").is_file()
    for tag in ("dc", "le"):
        with open(out / f"dam_{tag}_profiles.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert {r["line"] for r in rows} == {"vertical_1", "vertical_2", "horizontal_1"}
        assert len(rows) > 30
        assert all(math.isfinite(float(r["dlsm_u_m"])) for r in rows)
        # a row without a FEM value is one whose tributary centroid lies outside the solid
        # (a cut cube's corner at a line's end), as many as the comparison left out
        missing = sum(not math.isfinite(float(r["fem_u_m"])) for r in rows)
        assert missing == m[("le_" if tag == "le" else "") + "rows_outside_solid"] <= 2
        # settlement is downward on the vertical lines at every row above the fixed foundation row
        vert = [r for r in rows if r["line"] != "horizontal_1" and float(r["y_m"]) > 3.0]
        assert all(float(r["dlsm_u_m"]) < 0 and float(r["fem_u_m"]) < 0 for r in vert)
