"""Bond breakage (Eq. 11): a bond breaks at exactly u_n*, normal and shear together, for good."""

import numpy as np
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import ElasticMaterial
from dlsm.solvers.run import Increment
from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN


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
    assert st.bond_state[0] == BOND_ACTIVE
    assert st.fn[0] == kn * 0.875  # Eq. 11 accumulated while u_n < u_n*
    ex.advance(st, 1)  # this check sees u_n = 1.0 = u_n*: breaks
    assert st.bond_state[0] == BOND_BROKEN
    assert st.fn[0] == 0.0 and np.all(st.fs[0] == 0.0)
    assert np.all(st.force[1] == 0.0)
    st.v_presc[1, 0] = -0.25  # push back well below u_n*: it stays broken, no force
    ex.advance(st, 10)
    assert st.u[1, 0] < 0
    assert st.bond_state[0] == BOND_BROKEN
    assert st.fn[0] == 0.0 and np.all(st.force == 0.0)
    assert st.n_broken() == 1


def test_no_breakage_check_unless_asked():
    st = pulled_pair(1.0, fracture=False)
    st.v_presc[1, 0] = 0.125
    ex.advance(st, 20)
    assert st.bond_state[0] == BOND_ACTIVE
    assert st.fn[0] > 0


def breaks_seen_at_their_check(monkeypatch) -> dict:
    """Steps every explicit.advance call one step at a time (the same steps: the stress is
    computed where the call would have computed it) and records, for each step, u_n of every
    bond the step checked, from the displacements the check saw (the step's start: the bond
    pass runs before the particles move). Returns lists of (u_n, u_n*, round-off bound) for
    the bonds that broke in their step and for those that stayed intact."""
    real = ex.advance
    seen = {"broke": [], "held": []}

    def stepwise(st, n_steps, want_stress=True, **kw):
        broken = 0
        for k in range(n_steps):
            u, before = st.u.copy(), st.bond_state.copy()
            broken += real(st, 1, want_stress and k == n_steps - 1, **kw)
            checked = before == BOND_ACTIVE
            du = u[st.bond_j[checked]] - u[st.bond_i[checked]]
            n = st.lattice.n0[checked]
            un = np.einsum("ij,ij->i", n, du) - st.un_ref[checked]
            # u_n as the kernel forms it (three products, a sum, minus un_ref, contractions
            # allowed): a few ulps of the magnitudes summed, 8 eps of them bounds it
            scale = (np.abs(n) * (np.abs(u[st.bond_j[checked]]) + np.abs(u[st.bond_i[checked]]))).sum(axis=1)
            tol = 8 * np.finfo(float).eps * (scale + np.abs(st.un_ref[checked]))
            broke = st.bond_state[checked] == BOND_BROKEN
            for key, m in (("broke", broke), ("held", ~broke)):
                seen[key].append((un[m], st.un_star[checked][m], tol[m]))
        return broken

    monkeypatch.setattr(ex, "advance", stepwise)
    return seen


def test_compression_never_breaks_and_a_bar_fails_in_tension(monkeypatch):
    # A bar pulled at one end: the bonds crossing the most stretched section break; the bar
    # then carries no load. A compressed bar under the same |u| keeps all its bonds.
    seen = breaks_seen_at_their_check(monkeypatch)
    for sign in (+1.0, -1.0):
        seen["broke"].clear()
        seen["held"].clear()
        lat = cubic_box_lattice((6, 2, 2), 0.01)
        st = new_state(lat, ElasticMaterial(1.0e7, 0.2), 1000.0,
                       EngineSettings(chi=0.6, fracture=True, un_star_m=2e-4))
        c = Conditions(lat)
        c.fix("x0")
        c.displacement_control("pull", "x1", 0)
        incs = [Increment(displacements_m={"pull": sign * k * 2e-4}) for k in range(1, 6)]
        hist = ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-4, max_steps=3000),
                               measure_sets=["x1"], progress=False)
        pull = np.array(hist.reaction["x1"])[:, 0]
        if sign > 0:
            assert st.n_broken() > 0
            # peak first, then a section has parted: the reaction falls to (near) zero
            assert abs(pull[-1]) < 1e-3 * np.max(np.abs(pull))
            # Eq. 11 at the check of the step a bond broke in: u_n >= u_n* (after the break the
            # parted pieces move apart: the end state's u_n is not the one it broke at); every
            # broken bond was seen breaking, once
            un, star, tol = (np.concatenate(a) for a in zip(*seen["broke"]))
            assert un.size == st.n_broken()
            assert np.all(un >= star - tol)
        else:
            assert st.n_broken() == 0
        # and a bond that held at its check had u_n < u_n*: it breaks at the first check past it
        un, star, tol = (np.concatenate(a) for a in zip(*seen["held"]))
        assert un.size > 0 and np.all(un < star + tol)
