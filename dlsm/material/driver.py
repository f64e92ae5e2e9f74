"""Material-point driver: drained triaxial curves of the Duncan-Chang model.

Drained conventional triaxial compression: sigma3 constant, sigma1 = sigma3 + q increases,
strain controlled in the axial strain eps1. With the tangent law (E_t, nu_t from
:func:`dlsm.material.duncan_chang.dc_tangent`) and a constant lateral stress,

    dq/deps1 = E_t(sigma3 + q, sigma3),      deps_vol/deps1 = 1 - 2 nu(sigma3 + q, sigma3),

(d eps3 = -nu dsigma1 / E_t, eps_vol = eps1 + 2 eps3). Integrated with Heun's method (explicit
trapezoidal rule, second order), ``substeps`` sub-steps per output interval. Units: kPa,
strains as fractions, compression positive, eps_vol > 0 = contraction.

This is the reference that the DLSM and FEM triaxial runs are checked against.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from dlsm.material.duncan_chang import DCParams, DCSettings, dc_tangent, pack


class Curves(NamedTuple):
    eps_axial: np.ndarray  # fraction, compression positive
    q_kpa: np.ndarray  # sigma1 - sigma3, kPa
    eps_vol: np.ndarray  # fraction, > 0 contraction
    flags: np.ndarray  # OR of dc_tangent flags met inside each output interval (0 at the start)


@numba.njit(cache=True)
def integrate_triaxial(eps_grid: np.ndarray, sigma3_kpa: float, packed: np.ndarray, substeps: int):
    """Heun integration of the drained triaxial path over an increasing eps1 grid starting at 0
    state (q = 0, eps_vol = 0 at eps_grid[0]). Returns (q_kpa, eps_vol, flags) on the grid."""
    n = eps_grid.size
    q_out = np.zeros(n)
    ev_out = np.zeros(n)
    fl_out = np.zeros(n, dtype=np.int64)
    q = 0.0
    ev = 0.0
    for i in range(1, n):
        h = (eps_grid[i] - eps_grid[i - 1]) / substeps
        fl = 0
        for _ in range(substeps):
            e1, nu1, f1 = dc_tangent(sigma3_kpa + q, sigma3_kpa, packed)
            qp = q + h * e1
            e2, nu2, f2 = dc_tangent(sigma3_kpa + qp, sigma3_kpa, packed)
            q += 0.5 * h * (e1 + e2)
            ev += 0.5 * h * ((1.0 - 2.0 * nu1) + (1.0 - 2.0 * nu2))
            fl |= f1 | f2
        q_out[i] = q
        ev_out[i] = ev
        fl_out[i] = fl
    return q_out, ev_out, fl_out


def predict_curves(
    params: DCParams,
    sigma3_kpa: float,
    eps_max: float = 0.15,
    n_steps: int = 600,
    settings: DCSettings = DCSettings(),
    substeps: int = 100,
    eps_axial: np.ndarray | None = None,
) -> Curves:
    """Drained triaxial curves at confinement ``sigma3_kpa`` (kPa, > 0).

    Output on ``n_steps + 1`` equally spaced axial strains 0..eps_max (fraction), or on the given
    increasing ``eps_axial`` grid (its first value is the start, q = eps_vol = 0 there). Each
    output interval is integrated with ``substeps`` Heun steps; the default 600 x 100 steps over
    0.15 reproduce the closed-form hyperbola to better than 1e-6 relative (tests).
    ``settings.modified`` selects the original (False) or modified (True, Eq. 10) Poisson ratio.
    """
    if not sigma3_kpa > 0:
        raise ValueError("sigma3_kpa must be > 0")
    if eps_axial is None:
        if not eps_max > 0 or n_steps < 1:
            raise ValueError("need eps_max > 0 and n_steps >= 1")
        grid = np.linspace(0.0, float(eps_max), int(n_steps) + 1)
    else:
        grid = np.ascontiguousarray(eps_axial, dtype=float)
        if grid.ndim != 1 or grid.size < 2 or np.any(np.diff(grid) <= 0):
            raise ValueError("eps_axial must be a strictly increasing 1-D grid")
    q, ev, fl = integrate_triaxial(grid, float(sigma3_kpa), pack(params, settings), int(substeps))
    return Curves(grid.copy(), q, ev, fl)
