"""Staged construction of a laterally confined layered column vs its closed form."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from reference_fem.elastic import Fixed, SolverSettings  # noqa: E402
from reference_fem.mesh import structured_box  # noqa: E402
from dlsm.material.models import ElasticMaterial  # noqa: E402
from reference_fem.staged import oedometer_settlement_m, solve_staged  # noqa: E402

H, E, NU, RHO = 10.0, 50e6, 0.3, 2000.0
M = E * (1 - NU) / ((1 + NU) * (1 - 2 * NU))
FIXED = [Fixed("z0"), Fixed("x0", (0,)), Fixed("x1", (0,)), Fixed("y0", (1,)), Fixed("y1", (1,))]


def test_closed_form_limits():
    z = np.linspace(0, H, 11)
    g = RHO * 9.81
    assert np.allclose(oedometer_settlement_m(z, H, 1, g, M), g * (H * z - z**2 / 2) / M)
    # many thin layers: w -> gamma z (H - z) / M. These z lie on layer tops, which also count
    # their own layer's compression: w_n - w_inf <= gamma h z / M, i.e. <= 4 h / H of the peak
    for n in (100, 1000):
        w = oedometer_settlement_m(z, H, n, g, M)
        err = np.abs(w - g * z * (H - z) / M).max() / (g * H**2 / 4 / M)
        assert 0.5 * 4 / n < err <= 4.0 / n * (1 + 1e-9)


@pytest.mark.parametrize("n_stages", [1, 10])
def test_layered_column_staged_settlement(n_stages):
    """P2 on a mesh whose layer boundaries are element faces: the exact 1-D displacement of each
    stage is piecewise quadratic in z, so the FEM is exact at the nodes up to the inactive-cell
    stiffness (1e-9 relative) and round-off; we allow 1e-6 of the largest settlement."""
    s = structured_box((1.0, 1.0, H), (2, 2, 20), layers=10, name="column")
    if n_stages == 1:
        stages = [[f"layer_{i}" for i in range(1, 11)]]
    else:
        stages = [[f"layer_{i}"] for i in range(1, 11)]
    res = solve_staged(s, stages, ElasticMaterial(E, NU), RHO, FIXED, degree=2, n_line=41,
                       solver=SolverSettings(method="lu"))
    rec = res.lines["axis"]
    z = rec["points"][:, 2]  # 41 points = the P2 nodes on the axis (0.25 m apart)
    w = -rec["u_m"][-1][:, 2]
    ex = oedometer_settlement_m(z, H, n_stages, RHO * 9.81, M)
    assert np.abs(w - ex).max() < 1e-6 * ex.max()
    assert np.abs(rec["u_m"][-1][:, :2]).max() < 1e-9 * ex.max()  # no horizontal motion
    if n_stages == 10:
        # after stage k only z <= k h is placed; above it the samples are NaN
        first = rec["u_m"][0]
        assert np.all(np.isnan(first[z > 1.0 + 1e-9, 2])) and not np.any(np.isnan(first[z <= 1.0, 2]))
        ex1 = oedometer_settlement_m(z[z <= 1.0], 1.0, 1, RHO * 9.81, M)
        assert np.abs(-first[z <= 1.0, 2] - ex1).max() < 1e-6 * ex.max()
