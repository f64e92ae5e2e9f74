"""Event-driven breakage in the implicit quasi-static solver (dlsm.solvers.implicit): it breaks
the bonds the explicit engine breaks, at u_n >= u_n* only (Eq. 11), for good; a cascade that
does not settle halves the increment and the run still ends separated."""

import numpy as np
import pytest
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1, DCSettings
from dlsm.solvers import explicit as ex
from dlsm.solvers import implicit as im
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.solvers.run import Increment
from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN

E = 1.0e7  # Pa
H = 0.01  # m
US = 2e-4  # m, u_n* of the weak section
EX_TOL = 1e-4  # explicit relaxation tolerance (unbalanced-force ratio)


def weak_section_bar(scatter: bool):
    """An 8 x 4 x 4 bar, both ends held, the x1 end pulled; the bonds crossing the mid section
    have u_n* = US (scatter: uniform random in [0.5, 1] US), all others 10 US."""
    lat = cubic_box_lattice((8, 4, 4), H)
    st = new_state(lat, ElasticMaterial(E, 0.2), 1000.0, EngineSettings(fracture=True, un_star_m=US))
    x = lat.x0[:, 0]
    xs = np.unique(x)
    xm = 0.5 * (xs[3] + xs[4])
    xi, xj = x[st.bond_i], x[st.bond_j]
    cross = (np.minimum(xi, xj) < xm) & (np.maximum(xi, xj) > xm)
    st.un_star[:] = 10 * US
    st.un_star[cross] = US * (np.random.default_rng(0).uniform(0.5, 1.0, cross.sum()) if scatter else 1.0)
    c = Conditions(lat)
    c.fix("x0")
    c.fix("x1")
    c.displacement_control("pull", "x1", 0)
    return lat, st, c, cross


def pulls(n: int) -> list:
    return [Increment(displacements_m={"pull": k * 0.5 * US}) for k in range(1, n + 1)]


def run_implicit(st, c, incs, settings=im.ImplicitSettings(tol=1e-8)):
    """One increment per call on one linear system; per increment: pull force and the force sum
    (denominator of the unbalanced-force ratio)."""
    stats = im.ImplicitStats()
    system = im.LinearSystem(sticky=True)
    pull, den, states = [], [], []
    try:
        for inc in incs:
            h = im.quasi_static(st, c, [inc], settings, measure_sets=["x1"], progress=False,
                                stats=stats, system=system)
            assert h.converged[0]
            pull.append(h.reaction["x1"][0][0])
            den.append(im.force_sum(st))
            states.append(st.bond_state.copy())
    finally:
        system.close()
    return np.array(pull), np.array(den), states, stats


def test_implicit_breaks_the_explicit_crack_and_the_peak_agrees():
    lat, st, c, cross = weak_section_bar(scatter=True)
    incs = pulls(13)
    h = ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=EX_TOL, max_steps=5000),
                        measure_sets=["x1"], progress=False)
    f_ex = np.array(h.reaction["x1"])[:, 0]
    broken_ex = st.bond_state == BOND_BROKEN
    lat, st, c, cross = weak_section_bar(scatter=True)
    f_im, den, _, stats = run_implicit(st, c, incs)
    broken_im = st.bond_state == BOND_BROKEN
    # the same crack: exactly the weak section, in both solvers
    assert np.array_equal(broken_ex, cross)
    assert np.array_equal(broken_im, cross)
    assert stats.break_events == cross.sum()  # one bond per event (the reference)
    # the same peak, in the same increment. The explicit relaxation stops once the unbalanced
    # forces sum to EX_TOL x the force sum; the grip's reaction differs from the force carried
    # through any section by at most that sum (free-body equilibrium of the particles between),
    # so the two peaks may differ by EX_TOL x the force sum at the peak (the implicit run is
    # converged to 1e-8 of it).
    k = int(np.argmax(f_ex))
    assert int(np.argmax(f_im)) == k
    assert abs(f_ex[k] - f_im[k]) <= EX_TOL * den[k]
    # both parted: no load carried at the end (round-off of the free halves)
    assert abs(f_im[-1]) < 1e-6 * f_im[k] and abs(f_ex[-1]) < 1e-3 * f_ex[k]


def test_a_bond_breaks_only_at_un_star_and_never_heals(monkeypatch):
    lat, st, c, cross = weak_section_bar(scatter=True)
    seen = []
    real = im.break_bonds

    def checked(state, idx):
        un = im.bond_normal_deformation(state)
        assert np.all(state.bond_state[idx] == BOND_ACTIVE)  # broken once only
        assert np.all(un[idx] >= state.un_star[idx])  # Eq. 11: never below u_n*
        seen.append(np.asarray(idx).copy())
        real(state, idx)

    monkeypatch.setattr(im.driver, "break_bonds", checked)  # what the cascade calls
    incs = pulls(13) + [Increment(displacements_m={"pull": -2 * US})]  # then push back
    _, _, states, _ = run_implicit(st, c, incs)
    assert sum(s.size for s in seen) == cross.sum()
    prev = np.zeros(st.n_bonds, dtype=bool)
    for bs in states:
        b = bs == BOND_BROKEN
        assert np.all(b[prev])  # never heals, compression included
        prev = b
    un = im.bond_normal_deformation(st)
    act = st.bond_state == BOND_ACTIVE
    assert np.all(un[act] < st.un_star[act])  # settled: no active bond over u_n*
    assert np.all(st.bforce[st.bond_state == BOND_BROKEN] == 0.0)


def test_single_bond_breaks_at_exactly_un_star():
    lat = cubic_box_lattice((2, 1, 1), 1.0)  # two particles, one bond along x
    st = new_state(lat, ElasticMaterial(1.0e6, 0.2), 1000.0, EngineSettings(fracture=True, un_star_m=1.0))
    c = Conditions(lat)
    c.fix_particles([0])
    c.fix_particles([1], (1, 2))
    c.displacement_control("pull", "x1", 0)
    kn = st.bond_stiffness()[0][0]
    for u, state in ((0.5, BOND_ACTIVE), (0.875, BOND_ACTIVE),
                     (1.0, BOND_BROKEN), (-0.5, BOND_BROKEN)):
        im.quasi_static(st, c, [Increment(displacements_m={"pull": u})], progress=False)
        assert st.bond_state[0] == state, u
        # the force is k_n u while it holds (round-off of the accumulated increments), zero once broken
        assert st.fn[0] == pytest.approx(kn * u if state == BOND_ACTIVE else 0.0, rel=1e-15, abs=0.0)


def test_halving_engages_on_a_cascade_and_the_bar_separates():
    # all bonds of the section share u_n*: the face bonds reach it together, each break loads
    # the rest, so one event cannot settle the section
    lat, st, c, cross = weak_section_bar(scatter=False)
    settings = im.ImplicitSettings(tol=1e-8, max_events=4, max_halvings=2)
    f, _, _, stats = run_implicit(st, c, pulls(24), settings)
    assert stats.halvings > 0
    assert max(stats.halvings_per_increment) <= settings.max_halvings
    assert stats.uncapped > 0  # at the smallest sub-increment the cascade ran to its end
    broken = st.bond_state == BOND_BROKEN
    assert np.array_equal(broken, cross)  # the section, nothing else
    for name in ("u", "force", "stress", "bforce"):
        assert np.all(np.isfinite(getattr(st, name))), name
    # separated: no load carried (round-off of the free halves)
    assert abs(f[-1]) < 1e-6 * np.max(np.abs(f))


def test_batched_ties_give_the_same_crack():
    # break_band batches bonds whose overload is within the band of the largest: on the
    # scattered section (distinct strengths) a band of 1e-9 batches nothing, a wide band (0.5)
    # breaks several per event and still cuts the same section
    lat, st, c, cross = weak_section_bar(scatter=True)
    _, _, _, stats = run_implicit(st, c, pulls(13), im.ImplicitSettings(tol=1e-8, break_band=0.5))
    assert np.array_equal(st.bond_state == BOND_BROKEN, cross)
    assert stats.break_events < cross.sum()


def test_dc_displacement_increment_reaches_its_target():
    # the trapezoidal predictor restores the increment's start; the corrector must still apply
    # the prescribed displacement (it once ran with none)
    lat = cubic_box_lattice((4, 4, 4), H)
    st = new_state(lat, DCMaterial(TABLE1["I"], DCSettings(nu_cap=0.25)), 2000.0, EngineSettings())
    c = Conditions(lat)
    c.fix("x0")
    c.displacement_control("pull", "x1", 0)
    h = im.quasi_static(st, c, [Increment(displacements_m={"pull": 1e-5})], measure_sets=["x1"],
                        progress=False)
    idx = lat.sets["x1"]
    assert np.all(st.u[idx, 0] == pytest.approx(1e-5, rel=1e-12))
    assert h.reaction["x1"][0][0] > 0  # tension carried
    assert h.converged[0]
