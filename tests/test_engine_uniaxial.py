"""Uniaxial stress on a cube: apparent E and nu from boundary measurements (Eqs. 28-31)."""

import functools

import numpy as np
import pytest

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import ElasticMaterial
from dlsm.solvers.run import Increment

E = 30.0e9
NU = 0.3
P = 1.0e6


@functools.lru_cache(maxsize=None)  # the n = 18 x-run serves two tests
def apparent(n: int, axis: int, form: str = "incremental"):
    """Rollers on the three near faces, pressure P on the far face normal to ``axis``."""
    h = 1.0e-3
    lat = cubic_box_lattice((n, n, n), h)
    st = new_state(lat, ElasticMaterial(E, NU), 2450.0, EngineSettings(form=form))
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    far = measure.face_pair(axis)[1]
    c.pressure(far, P)
    near = measure.face_pair(axis)[0]
    hist = ex.quasi_static(st, c, [Increment()], ex.QuasiStaticSettings(tol=1e-5),
                           measure_sets=[near], progress=False)
    assert all(hist.converged)
    eps = measure.face_strains(lat, st.u)
    sigma = measure.face_stress(lat, near, hist.reaction[near][-1])[axis]  # Eq. 31 (support side)
    lateral = [a for a in range(3) if a != axis]
    return -sigma / eps[axis], [-eps[a] / eps[axis] for a in lateral], st


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_apparent_E_and_nu_within_3_percent_each_direction(axis):
    # 18 particles across: the lattice's boundary layer makes the cube softer by ~0.45/n
    # (measured 3.9 % at n=12, 2.8 % at 16, 2.2 % at 20; Richardson limit 1.002 E), so 3 % holds
    # from n = 16 on; n = 18 leaves margin for the relaxation tolerance (1e-5 unbalanced ratio).
    E_app, nus, _ = apparent(18, axis)
    assert E_app == pytest.approx(E, rel=0.03)
    for nu_app in nus:
        assert nu_app == pytest.approx(NU, rel=0.03)


def test_boundary_layer_error_vanishes_like_one_over_n():
    # E_app(n) = E (1 - c/n): the Richardson extrapolation of n = 10 and 18 must land on the
    # input E; the remaining O(1/n^2) term is below 1 % at these sizes.
    e10, _, _ = apparent(10, 0)
    e18, _, _ = apparent(18, 0)
    assert e10 < e18 < E  # softer, converging from below
    e_inf = (18 * e18 - 10 * e10) / 8
    assert e_inf == pytest.approx(E, rel=0.01)


def test_total_form_gives_the_same_answer_as_incremental():
    # Constant E, nu: sum of k v dt equals k u up to round-off, so the two forms take the same
    # relaxation path; only round-off accumulated over ~1e3 steps separates them.
    _, _, a = apparent(6, 0, "incremental")
    _, _, b = apparent(6, 0, "total")
    assert a.steps == b.steps
    assert np.max(np.abs(a.u - b.u)) <= 1e-9 * np.max(np.abs(a.u))
    assert np.max(np.abs(a.stress - b.stress)) <= 1e-9 * np.max(np.abs(a.stress))
