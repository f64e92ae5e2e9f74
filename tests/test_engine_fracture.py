"""Bond breakage (Eq. 11): a bond breaks at exactly u_n*, normal and shear together, for good."""

import numpy as np

from dlsm import kernels
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import ElasticMaterial


def pulled_pair(un_star: float, fracture: bool = True):
    lat = cubic_box_lattice((2, 1, 1), 1.0)  # two particles, one bond along x
    st = new_state(lat, ElasticMaterial(1.0e6, 0.2), 1000.0,
                   EngineSettings(chi=0.0, fracture=fracture, un_star_m=un_star if fracture else None))
    c = Conditions(lat)
    c.fix_particles([0])
    c.fix_particles([1], (1, 2))
    c.apply(st)
    st.dof_fixed[1, 0] = True
    st.dt = 1.0  # binary-exact steps: u_n grows by exactly 0.125 m per step
    return st


def test_bond_breaks_at_exactly_un_star_and_never_heals():
    st = pulled_pair(1.0)
    kn = st.bond_stiffness()[0][0]
    st.v_presc[1, 0] = 0.125
    ex.advance(st, 8)  # the force update of step k sees u_n = 0.125 (k - 1)
    assert st.u[1, 0] == 1.0
    assert st.bond_state[0] == kernels.BOND_ACTIVE
    assert st.fn[0] == kn * 0.875  # Eq. 11 accumulated while u_n < u_n*
    ex.advance(st, 1)  # this check sees u_n = 1.0 = u_n*: breaks
    assert st.bond_state[0] == kernels.BOND_BROKEN
    assert st.fn[0] == 0.0 and np.all(st.fs[0] == 0.0)
    assert np.all(st.force[1] == 0.0)
    st.v_presc[1, 0] = -0.25  # push back well below u_n*: it stays broken, no force
    ex.advance(st, 10)
    assert st.u[1, 0] < 0
    assert st.bond_state[0] == kernels.BOND_BROKEN
    assert st.fn[0] == 0.0 and np.all(st.force == 0.0)
    assert st.n_broken() == 1


def test_no_breakage_check_unless_asked():
    st = pulled_pair(1.0, fracture=False)
    st.v_presc[1, 0] = 0.125
    ex.advance(st, 20)
    assert st.bond_state[0] == kernels.BOND_ACTIVE
    assert st.fn[0] > 0


def test_compression_never_breaks_and_a_bar_fails_in_tension():
    # A bar pulled at one end: the bonds crossing the most stretched section break; the bar
    # then carries no load. A compressed bar under the same |u| keeps all its bonds.
    for sign in (+1.0, -1.0):
        lat = cubic_box_lattice((6, 2, 2), 0.01)
        st = new_state(lat, ElasticMaterial(1.0e7, 0.2), 1000.0,
                       EngineSettings(chi=0.6, fracture=True, un_star_m=2e-4))
        c = Conditions(lat)
        c.fix("x0")
        c.displacement_control("pull", "x1", 0)
        incs = [ex.Increment(displacements_m={"pull": sign * k * 2e-4}) for k in range(1, 6)]
        hist = ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-4, max_steps=3000),
                               measure_sets=["x1"], progress=False)
        pull = np.array(hist.reaction["x1"])[:, 0]
        if sign > 0:
            assert st.n_broken() > 0
            # peak first, then a section has parted: the reaction falls to (near) zero
            assert abs(pull[-1]) < 1e-3 * np.max(np.abs(pull))
            # the broken bonds all have a tensile normal deformation >= u_n*
            b = st.bond_state == kernels.BOND_BROKEN
            un = np.einsum("ij,ij->i", lat.n0[b], st.u[st.bond_j[b]] - st.u[st.bond_i[b]])
            assert np.all(un > 0)
        else:
            assert st.n_broken() == 0
