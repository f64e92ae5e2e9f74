"""Undamped elastic vibration: energy and momentum (Eqs. 21-22, leapfrog)."""

import numpy as np
import pytest
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import ElasticMaterial
from dlsm.kernels import diagnostics

E = 1.0e9
RHO = 2000.0


def vibrate(nu: float, transits: float, n: int = 8):
    h = 0.1
    L = n * h
    lat = cubic_box_lattice((n, n, n), h)
    st = new_state(lat, ElasticMaterial(E, nu), RHO, EngineSettings(chi=0.0))
    x = lat.x0
    st.v[:, 0] = 1e-3 * np.sin(np.pi * x[:, 0] / L) * np.cos(np.pi * x[:, 1] / L)
    st.v[:, 1] = 0.5e-3 * np.cos(np.pi * x[:, 2] / L)
    st.v[:, 2] = 0.3e-3 * np.sin(2 * np.pi * x[:, 0] / L)
    ex.set_time_step(st)
    c_p = np.sqrt(E * (1 - nu) / ((1 + nu) * (1 - 2 * nu)) / RHO)
    n_steps = int(transits * (L / c_p) / st.dt)
    energy = []
    p0 = diagnostics.momentum(st.mass, st.v)
    ex.dynamic(st, Conditions(lat), n_steps, every=10, callback=lambda s: energy.append(ex.total_energy(s)),
               progress=False)
    return np.array(energy), p0, diagnostics.momentum(st.mass, st.v), st


def test_energy_conserved_over_ten_transits_for_central_springs():
    # nu = 0.25 gives k_s = 0: pure central springs, a true potential (Eq. 26). Leapfrog's energy
    # error is O((omega dt)^2) and bounded; for the excited modes (omega dt < 0.2) that is far
    # below 1 %. Measured: 2e-4.
    e, _, _, _ = vibrate(0.25, 10)
    assert np.max(np.abs(e - e[0])) <= 0.01 * e[0]


@pytest.mark.parametrize("nu", [0.2, 0.3])
def test_energy_bounded_with_the_shear_spring(nu):
    # With k_s != 0 the DLSM shear force (bond share of the least-squares strain, Eq. 18) is not
    # the gradient of Eq. 26's energy (the stiffness is 1-2 % non-symmetric), so that energy
    # oscillates: measured +-2 % (nu = 0.2) and +-5 % (0.3) over 10-60 transits, no trend, as the
    # spectrum is real below nu = 0.355 (test_engine_stability). A growth (flutter, unstable
    # time step) would leave this band within 20 transits.
    e, _, _, _ = vibrate(nu, 20)
    assert np.max(np.abs(e - e[0])) <= 0.10 * e[0]
    assert np.all(np.isfinite(e))


@pytest.mark.parametrize("nu", [0.2, 0.25, 0.3])
def test_linear_momentum_conserved_to_round_off(nu):
    # Every bond puts equal and opposite forces on its two particles: the total force is zero up
    # to round-off (16 digits) on each of the ~1e3 steps.
    _, p0, p1, st = vibrate(nu, 10)
    scale = float(np.sum(st.mass * np.abs(st.v).max()))
    assert np.max(np.abs(p1 - p0)) <= 1e-12 * scale
