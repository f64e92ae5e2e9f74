"""Incremental Duncan-Chang FEM on the homogeneous triaxial cube vs the material-point driver."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from dlsm.geometry.scenes import triaxial_cube as cube_scene  # noqa: E402
from dlsm.material.driver import predict_curves  # noqa: E402
from dlsm.material.duncan_chang import TABLE1  # noqa: E402
from reference_fem.duncan_chang import triaxial_cube  # noqa: E402


def _errors(res, params, s3):
    ref = predict_curves(params, s3, eps_axial=res.eps_axial)  # driver: Heun, 100 substeps
    eq = np.abs(res.q_kpa - ref.q_kpa).max() / np.abs(ref.q_kpa).max()
    ev = np.abs(res.eps_vol - ref.eps_vol).max() / np.abs(ref.eps_vol).max()
    return eq, ev


@pytest.mark.parametrize("rock,s3", [("II", 300.0), ("I", 1500.0)])
def test_triaxial_cube_matches_driver(rock, s3):
    """The cube is homogeneous, so the FEM is the material-point ODE integrated by the
    mid-increment scheme: q and eps_vol within 1 % of the driver; the
    state stays homogeneous (per-cell q spread at round-off)."""
    params = TABLE1[rock]
    res = triaxial_cube(params, s3, eps_max=0.15, n_increments=80, scene=cube_scene(mesh_size_m=0.01))
    eq, ev = _errors(res, params, s3)
    assert eq < 0.01 and ev < 0.01
    assert res.cell_q_spread_kpa < 1e-6 * np.abs(res.q_kpa).max()
    assert abs(res.q_kpa[0]) < 1e-6 * s3  # consolidation ends isotropic


def test_triaxial_increment_scheme_is_second_order():
    """Halving the increments cuts the error against the (much finer) driver by ~4 (second
    order); we require > 3 to allow the driver's own small error."""
    params = TABLE1["II"]
    scene = cube_scene(mesh_size_m=0.01)
    e40, _ = _errors(triaxial_cube(params, 300.0, n_increments=40, scene=scene), params, 300.0)
    e80, _ = _errors(triaxial_cube(params, 300.0, n_increments=80, scene=scene), params, 300.0)
    assert e40 / e80 > 3.0
