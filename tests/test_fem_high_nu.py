"""The FEM reference as nu -> 0.49: P1 locks, P2 converges (Lame cylinder), the P2 incremental
Duncan-Chang cube matches the material point at nu_cap 0.49, and the P2 staged DC machinery
reproduces the closed-form confined column when the tangent is constant."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from dlsm.material.driver import predict_curves  # noqa: E402
from dlsm.material.duncan_chang import FLAG_NU_CAP, TABLE1, DCParams, DCSettings  # noqa: E402
from dlsm.material.models import DCMaterial  # noqa: E402
from reference_fem.duncan_chang import triaxial_cube  # noqa: E402
from reference_fem.elastic import Fixed, SolverSettings  # noqa: E402
from reference_fem.lame import LameCylinder, solve_lame  # noqa: E402
from reference_fem.mesh import structured_box  # noqa: E402
from reference_fem.staged import oedometer_settlement_m, solve_staged  # noqa: E402


def test_lame_p1_locks_p2_converges_at_nu_049():
    """Thick cylinder, exact traction on the faceted faces (no geometric error). Locking is an
    error that grows with lambda/mu on a fixed mesh: lambda/mu is 2.3 at nu = 0.3 and 49 at
    0.49. P1 (n_r = 8): its error grows by more than 5x from nu 0.3 to 0.49 (the stiffness of
    the constrained volumetric modes; a locking-free element's error would not depend on
    lambda). P2: its displacement error converges at order > 2.5 from n_r = 4 to 8 at nu 0.49
    (L2 theory: 3) and stays within 10x of its nu = 0.3 error (the near-incompressible limit
    changes the constant, not the rate), and it is more than 50x below P1's on the same mesh."""
    e = {}
    for nu in (0.3, 0.49):
        for deg in (1, 2):
            for n in (4, 8):
                e[nu, deg, n] = solve_lame(LameCylinder(nu=nu), n, deg).err_u
    assert e[0.49, 1, 8] > 5.0 * e[0.3, 1, 8]  # P1 locks
    order = np.log(e[0.49, 2, 4] / e[0.49, 2, 8]) / np.log(2.0)
    assert order > 2.5
    assert e[0.49, 2, 8] < 10.0 * e[0.3, 2, 8]
    assert e[0.49, 1, 8] > 50.0 * e[0.49, 2, 8]


def _cube(degree: int, n_increments: int):
    # the cube is homogeneous (smooth platens): 2 x 2 x 2 boxes of Kuhn tetrahedra are exact
    scene = structured_box((0.02, 0.02, 0.02), (2, 2, 2), name="cube")
    return triaxial_cube(TABLE1["I"], 300.0, 0.15, n_increments, DCSettings(nu_cap=0.49), scene=scene,
                         n_consolidation=3, degree=degree)


def test_triaxial_cube_p2_matches_material_point_at_nu_cap_049():
    """Rockfill I at 300 kPa reaches the cap (nu_t > 0.49), so this runs at nu = 0.49. The
    state is homogeneous, so P2 (4 points per cell) and P1 are both the material-point ODE
    integrated by the mid-increment scheme: P2 within 1 % of the driver in q and eps_vol
    (the increment error at 40 steps; 80 steps cut it by > 3, second order, allowing the
    driver's own error), P1 and P2 equal to round-off (1e-9 of q), the per-point q spread at
    round-off."""
    params, st = TABLE1["I"], DCSettings(nu_cap=0.49)
    r40, r80 = _cube(2, 40), _cube(2, 80)
    assert r40.flags & FLAG_NU_CAP

    def err(r):
        mp = predict_curves(params, 300.0, settings=st, eps_axial=r.eps_axial)
        return (np.abs(r.q_kpa - mp.q_kpa).max() / np.abs(mp.q_kpa).max(),
                np.abs(r.eps_vol - mp.eps_vol).max() / np.abs(mp.eps_vol).max())

    eq40, ev40 = err(r40)
    eq80, _ = err(r80)
    assert eq40 < 0.01 and ev40 < 0.01
    assert eq40 / eq80 > 3.0
    assert r40.cell_q_spread_kpa < 1e-6 * np.abs(r40.q_kpa).max()
    p1 = _cube(1, 40)
    assert np.abs(p1.q_kpa - r40.q_kpa).max() < 1e-9 * np.abs(r40.q_kpa).max()
    assert np.abs(p1.eps_vol - r40.eps_vol).max() < 1e-9 * np.abs(r40.eps_vol).max()


def test_staged_dc_p2_constant_tangent_is_the_closed_form_column():
    """Duncan-Chang parameters that make the tangent constant (n = 0: E_i = K p_a; R_f ~ 0:
    E_t = E_i; D = F = 0 and Eq. 10 off: nu_t = G = 0.49). The staged P2 DC run (quadrature
    state, mid-increment steps, equilibrium correction, activation) must then be the linear
    confined column: its exact 1-D displacement is piecewise quadratic in z, so P2 is exact at
    the nodes up to the inactive cells' 1e-9 stiffness and round-off; we allow 1e-6 of the
    peak settlement."""
    H, rho = 10.0, 2000.0
    params = DCParams(c_kpa=50.0, phi_deg=35.0, K=500.0, n=0.0, Rf=1e-9, G=0.49, F=0.0, D=0.0)
    st = DCSettings(modified=False, nu_cap=0.49)
    E = params.K * params.pa_kpa * 1e3
    M = E * (1 - 0.49) / ((1 + 0.49) * (1 - 2 * 0.49))
    s = structured_box((1.0, 1.0, H), (2, 2, 20), layers=10, name="column")
    fixed = [Fixed("z0"), Fixed("x0", (0,)), Fixed("x1", (0,)), Fixed("y0", (1,)), Fixed("y1", (1,))]
    res = solve_staged(s, [[f"layer_{i}"] for i in range(1, 11)], DCMaterial(params, st), rho, fixed, degree=2,
                       n_sub=2, n_line=41, solver=SolverSettings(method="lu"))
    z = res.lines["axis"]["points"][:, 2]  # the P2 nodes on the axis
    w = -res.lines["axis"]["u_m"][-1][:, 2]
    ex = oedometer_settlement_m(z, H, 10, rho * 9.81, M)
    assert np.abs(w - ex).max() < 1e-6 * ex.max()
    # the carried stress is the column's: sigma_zz = -rho g (H - z) at every quadrature point
    sz = res.extra["point_stress_pa"][:, 2, 2]
    zq = res.extra["point_x_m"][:, 2]
    assert np.abs(sz + rho * 9.81 * (H - zq)).max() < 1e-6 * rho * 9.81 * H
