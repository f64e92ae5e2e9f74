"""Stability limit of the default lattice (simple cubic, 18 neighbours) in nu.

The linearised stiffness K = -dF/du is not symmetric (the shear spring acts on the bond share
of the least-squares strain), so stability is read from its eigenvalues: a damped (quasi-static)
run converges while every non-rigid eigenvalue has a positive real part; an undamped run stays
bounded only while they are also real. Measured on free 6^3 and 8^3 lattices (step 0.01):
real parts positive up to nu = 0.44 (0.445 on 6^3), negative from 0.45; complex pairs from
nu ~ 0.355. dlsm.state.NU_DC_MAX, NU_STABLE_MAX / NU_DYNAMIC_MAX record the two limits.
"""

import numpy as np
import pytest

from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import DCSettings
from dlsm.solvers import explicit as ex
from dlsm.state import NU_DC_MAX, NU_DYNAMIC_MAX, NU_STABLE_MAX, EngineSettings, new_state
from dlsm.material.models import ElasticMaterial
from dlsm.solvers.run import Increment
from dlsm.operations import dense_stiffness
from dlsm.operations import internal_force


def spectrum(nu: float, n: int = 6):
    lat = cubic_box_lattice((n, n, n), 1.0)
    st = new_state(lat, ElasticMaterial(1.0, nu), 1.0, EngineSettings(form="total"))
    lam = np.linalg.eigvals(dense_stiffness(st)) / st.kn_p[0]
    rigid = np.argsort(np.abs(lam))[:6]  # 3 translations + 3 rotations give zero force
    assert np.max(np.abs(lam[rigid])) < 1e-8
    return np.delete(lam, rigid)


def test_stiffness_is_not_symmetric_but_force_is_rotation_free():
    lat = cubic_box_lattice((4, 4, 4), 1.0)
    st = new_state(lat, ElasticMaterial(1.0, 0.3), 1.0, EngineSettings(form="total"))
    K = dense_stiffness(st)
    asym = np.max(np.abs(K - K.T)) / np.max(np.abs(K))
    assert 1e-3 < asym < 0.05  # SPEC.md: ~2 % at nu = 0.3 (we see 0.9 % on the largest entry)
    w = np.cross(np.array([0.3, -0.2, 0.5]), lat.x0)  # infinitesimal rotation: no bond strain
    assert np.max(np.abs(internal_force(st, w))) < 1e-12 * st.kn_p[0]


@pytest.mark.parametrize("nu", [0.0, 0.3, NU_STABLE_MAX - 0.01, NU_STABLE_MAX])
def test_statically_stable_up_to_the_limit(nu):
    lam = spectrum(nu)
    assert lam.real.min() > 1e-3  # measured >= 0.033 (in units of k_n) up to 0.44


def test_unstable_beyond_the_limit():
    lam = spectrum(NU_STABLE_MAX + 0.02)
    assert lam.real.min() < 0


def test_real_spectrum_for_dynamics_below_dynamic_limit():
    lam = spectrum(NU_DYNAMIC_MAX)
    assert np.max(np.abs(lam.imag)) < 1e-6  # only round-off: undamped motion stays bounded
    lam = spectrum(0.40)
    assert np.max(np.abs(lam.imag)) > 1e-3  # flutter pairs: an undamped run grows slowly


def test_duncan_chang_nu_cap_is_below_the_stability_limit():
    # The DC material caps nu_t (and Eq. 10 tends to nu* = 0.42); both must keep k_n, k_s in the
    # range where the lattice is stable.
    # The default cap stays below the uniform-stiffness limit; the cap for runs to failure and
    # fracture, NU_DC_MAX, keeps every shear spring non-negative (Eq. 20: 1 - 4 nu >= 0).
    from dlsm.material.duncan_chang import spring_constants

    s = DCSettings()
    assert s.nu_cap <= NU_STABLE_MAX
    assert s.nu_star <= NU_STABLE_MAX
    assert spring_constants(1.0e8, NU_DC_MAX, 1.0)[1] >= 0.0


def dc_cube_runs(nu_cap: float) -> bool:
    from dlsm import measure
    from dlsm.conditions import Conditions
    from dlsm.material.duncan_chang import TABLE1
    from dlsm.material.models import DCMaterial

    lat = cubic_box_lattice((6, 6, 6), 1.0e-3)
    st = new_state(lat, DCMaterial(TABLE1["I"], DCSettings(nu_cap=nu_cap, nu_star=nu_cap)), 2000.0,
                   EngineSettings())
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    for name in "xyz":
        c.pressure(f"{name}1", 1.0, name=name)
    incs = [Increment(factors=dict(x=p, y=p, z=p)) for p in (50e3, 100e3, 200e3)]
    incs += [Increment(factors=dict(z=p)) for p in (300e3, 400e3, 500e3, 600e3)]
    try:
        hist = ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-4, max_steps=5000),
                               progress=False)
    except FloatingPointError:
        return False
    return all(hist.converged)


def test_duncan_chang_cube_runs_at_the_dc_nu_limit():
    # With E_t varying from particle to particle the limit is lower than for uniform stiffness
    # (random neighbour contrast 10 is unstable at 0.42 on 5^3; measured in the notes of
    # dlsm.state): the small load-controlled DC cube (below failure) runs at 0.38; runs to
    # failure need NU_DC_MAX = 0.25 (k_s >= 0), which must run too.
    from dlsm.state import NU_DC_MAX

    assert dc_cube_runs(NU_DC_MAX)
    assert dc_cube_runs(0.38)
