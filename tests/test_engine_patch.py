"""Uniform strain (patch) test of the DLSM springs and the fabric stress (Eqs. 12-20, 24)."""

import numpy as np
import pytest

from dlsm.lattice import cubic_box_lattice
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, bulk_alpha3d, new_state
from dlsm.material.models import ElasticMaterial

E = 2.0e9
EPS = np.array([[1.0e-4, 2.0e-5, -3.0e-5], [2.0e-5, -5.0e-5, 1.0e-5], [-3.0e-5, 1.0e-5, 7.0e-5]])


def continuum_stress(nu):
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    return lam * np.trace(EPS) * np.eye(3) + 2 * mu * EPS


def interior(lat, layers=2):
    n = np.round(lat.x0.max(axis=0) / lat.spacing + 0.5)
    x = lat.x0 / lat.spacing
    return np.all((x > layers) & (x < n - layers), axis=1)


@pytest.mark.parametrize("form", ["total", "incremental"])
@pytest.mark.parametrize("nu", [0.0, 0.2, 0.3, 0.4, 0.45])
def test_fabric_stress_equals_continuum_stress_in_the_interior(nu, form):
    lat = cubic_box_lattice((7, 7, 7), 0.05)
    st = new_state(lat, ElasticMaterial(E, nu), 2500.0, EngineSettings(form=form, chi=0.0))
    st.dt = 1.0e-6
    u = lat.x0 @ EPS.T
    if form == "total":
        st.u[:] = u
    else:  # one incremental step with the velocity that produces u in one dt (Eqs. 11, 17)
        st.v[:] = u / st.dt
    ex.advance(st, 1)
    sig = continuum_stress(nu)
    S = st.stress_tensor()[interior(lat)]
    # The simple-cubic 18-neighbour fabric is exactly isotropic (docs/model.md) and the least-squares
    # strain of a linear field is exact, so only round-off separates the two (1e-12 relative).
    # (sums of ~20 terms of mixed sign: 1e-10 relative is far above round-off, far below a bug)
    assert np.max(np.abs(S - sig)) <= 1e-10 * np.max(np.abs(sig))


def test_global_alpha_stiffens_the_interior_by_the_alpha_ratio():
    # Eq. 13 as printed (sum over the finite model) is smaller than the bulk value, so the
    # interior stress is exactly alpha_bulk / alpha_global times the continuum stress.
    lat = cubic_box_lattice((7, 7, 7), 0.05)
    # the paper's lattice throughout (the springs carry all of nu = 0.3)
    st = new_state(lat, ElasticMaterial(E, 0.3), 2500.0,
                   EngineSettings(form="total", alpha_mode="global", shear_model="paper"))
    st.u[:] = lat.x0 @ EPS.T
    ex.advance(st, 1)
    ratio = bulk_alpha3d(lat) / lat.alpha3d
    # n^3 cube: 3 n^2 (n - 1) face bonds (l0 = h) and 6 n (n - 1)^2 edge diagonals (l0^2 = 2 h^2)
    # over n^3 h^3, against 15/h in the bulk: the ratio is 15 n^3 / (3 n^2 (n - 1) + 12 n (n - 1)^2)
    n = 7
    assert ratio == pytest.approx(15 * n**3 / (3 * n**2 * (n - 1) + 12 * n * (n - 1) ** 2), rel=1e-12)
    S = st.stress_tensor()[interior(lat)]
    sig = continuum_stress(0.3)
    assert np.max(np.abs(S - ratio * sig)) <= 1e-10 * np.max(np.abs(sig))


def test_bulk_alpha_of_simple_cubic_is_15_over_h():
    h = 0.02
    # 6 face bonds of length h and 12 edge diagonals of sqrt(2) h, each shared by two particles
    assert bulk_alpha3d(cubic_box_lattice((5, 5, 5), h)) == pytest.approx(15.0 / h, rel=1e-12)


def test_fabric_stress_sums_to_the_virial_of_the_bond_forces():
    # Eq. 24 summed over particles: sum_i V_i sigma_i = sum_b sym(f_b (x) l_b) = -sum_i
    # sym(x_i (x) F_int,i) for ANY bond forces (each bond counted from both ends with 1/2).
    lat = cubic_box_lattice((5, 4, 3), 0.02)
    st = new_state(lat, ElasticMaterial(E, 0.3), 2500.0, EngineSettings(form="total", chi=0.0))
    st.u[:] = np.random.default_rng(1).normal(scale=1e-5, size=st.u.shape)
    st.dt = 1e-9
    ex.advance(st, 1)
    # the bonds' part of the stress: without the surface particles' missing-bond share
    bond_part = st.stress - st.surface_stress
    full = np.zeros((lat.n_particles, 3, 3))
    for c, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))):
        full[:, a, b] = full[:, b, a] = bond_part[:, c]
    lhs = np.einsum("i,ijk->jk", st.volume, full)
    rhs = -np.einsum("ij,ik->jk", lat.x0, st.force - st.fext)
    rhs = 0.5 * (rhs + rhs.T)
    assert np.max(np.abs(lhs - rhs)) <= 1e-10 * np.max(np.abs(lhs))
