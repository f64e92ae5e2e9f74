"""Hard cases for the explicit engine (issue 9), each with its expected behaviour: time step
at 0.9 and 1.1 of critical, stiffness contrast 1000, three particles across, a cascade of bond
breakage, mass scaling on/off, nu at and past the lattice's limit, Duncan-Chang caps and the
sigma3 floor, and the NaN/inf guard."""

import numpy as np
import pytest

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.errors import InputError
from dlsm.io import run_summary
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import (FLAG_NU_CAP, FLAG_SIGMA3_FLOOR, TABLE1, DCSettings,
                                        principal_material_kpa, tangent_moduli)
from dlsm.solvers import explicit as ex
from dlsm.state import NU_STABLE_MAX, EngineSettings, new_state
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.solvers.run import Increment
from dlsm.bonds import BOND_BROKEN

E = 1.0e7  # Pa
P = 1.0e4  # Pa
H = 0.01  # m


def vibrating_cube(dt_safety: float):
    """An undamped free elastic cube with random initial velocities (all modes excited)."""
    lat = cubic_box_lattice((5, 5, 5), H)
    st = new_state(lat, ElasticMaterial(E, 0.2), 1000.0, EngineSettings(chi=0.0, dt_safety=dt_safety))
    st.v[:] = np.random.default_rng(0).normal(scale=1e-3, size=st.v.shape)
    ex.set_time_step(st)
    return lat, st


def assert_energy_bounded(st, lat) -> None:
    """3000 undamped steps keep the total energy within 10 % of its start: leapfrog conserves a
    shadow energy, and the measured one (mean of the half-step velocities) oscillates by
    O((omega dt)^2) around it (1.5 % measured on the cube); an unstable mode would grow by
    orders of magnitude over 3000 steps."""
    energy = []
    ex.dynamic(st, Conditions(lat), 3000, every=10, progress=False,
               callback=lambda s: energy.append(ex.total_energy(s)))
    e = np.array(energy) / energy[0]
    assert np.all(np.isfinite(e))
    assert e.max() < 1.10 and e.min() > 0.90


def test_time_step_at_0_9_of_critical_keeps_the_energy_bounded():
    lat, st = vibrating_cube(0.9)
    assert st.dt == pytest.approx(0.9 * ex.critical_dt(st), rel=1e-15)
    assert_energy_bounded(st, lat)


def test_time_step_at_1_1_of_critical_is_refused_with_one_line():
    lat, st = vibrating_cube(1.0)
    st.dt = 1.1 * ex.critical_dt(st)  # set by hand past the critical step
    u0 = st.u.copy()
    with pytest.raises(FloatingPointError, match=r"exceeds the critical step .*\(1\.100 x\)") as exc:
        ex.dynamic(st, Conditions(lat), 100, progress=False)
    assert "\n" not in str(exc.value)
    assert np.array_equal(st.u, u0)  # refused before any step
    # dt_safety = 1 sits exactly at the critical step and runs
    ex.set_time_step(st)
    ex.advance(st, 5)
    # and the stiffness growing under a fixed dt is caught at the next advance
    st.kn_p *= 1.5
    with pytest.raises(FloatingPointError, match="exceeds the critical step"):
        ex.advance(st, 1)


def bar(shape, contrast=1.0, mass_scaling=True, tol=1e-6):
    """A bar along x under pressure P on x1, rollers on the three near faces (uniaxial stress).
    The far half (x > L/2) is ``contrast`` times stiffer."""
    lat = cubic_box_lattice(shape, H)
    st = new_state(lat, ElasticMaterial(E, 0.2), 1000.0, EngineSettings())
    stiff = lat.x0[:, 0] > lat.x0[:, 0].max() / 2
    for a in (st.kn_p, st.ks_p, st.E_t):
        a[stiff] *= contrast  # Eqs. 12, 20 are linear in E
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    c.pressure("x1", P)
    hist = ex.quasi_static(st, c, [Increment()],
                           ex.QuasiStaticSettings(tol=tol, max_steps=100_000, mass_scaling=mass_scaling),
                           measure_sets=["x0", "x1"], progress=False)
    return lat, st, hist, stiff


def layer_strain(lat, st, first: int, last: int) -> float:
    """Mean axial strain between particle layers ``first`` and ``last`` (0 at x0): the
    difference of their layer-mean u_x over their distance."""
    x = lat.x0[:, 0]
    xs = np.unique(x)
    u = [st.u[np.isclose(x, xs[k]), 0].mean() for k in (first, last)]
    return (u[1] - u[0]) / (xs[last] - xs[first])


def test_stiffness_contrast_1000_between_two_halves_reaches_equilibrium():
    lat, st, hist, stiff = bar((24, 3, 3), contrast=1000.0)
    assert all(hist.converged)
    assert np.all(np.isfinite(st.u))
    # statics: the support carries the applied load; the unbalanced-force ratio (1e-6) bounds
    # the imbalance, the soft half's slow modes leave ~1e-4 of the load (measured 6e-5)
    assert hist.reaction["x0"][-1][0] == pytest.approx(-hist.applied["x1"][-1][0], rel=1e-3)
    # Same stress P in both halves, and each half is the other's lattice with every spring
    # scaled by 1000 (Eqs. 12, 20 are linear in E): away from the ends and the interface (layers
    # 0-11 soft, 12-23 stiff) the strains are in the ratio 1000, exactly. The ends and the
    # interface add self-equilibrated disturbances, which decay like exp(-4.21 x / b) (Saint-
    # Venant: the first Papkovich-Fadle root; b = 6 h with the rollers' mirror images): a
    # factor 2 per layer. The soft strain is taken 3 or more layers from its ends, the stiff
    # one 7 or more past the interface, where the disturbance (at the interface of the order
    # of twice the stiff strain: the soft neighbours enter the stiff particles' least-squares
    # strain) is down to 2 * 2^-7 = 1.6 %, and 2 layers before the loaded face.
    ratio = layer_strain(lat, st, 3, 8) / layer_strain(lat, st, 19, 21)
    assert ratio == pytest.approx(1000.0, rel=0.02)


def test_three_particles_across_runs_and_is_softer_than_the_continuum():
    lat, st, hist, _ = bar((3, 3, 3))
    assert all(hist.converged)
    eps = measure.face_strains(lat, st.u)[0]
    # Under a uniform strain the force across a section is carried by the bonds crossing it:
    # per column one axial bond (k_n h) and four diagonals (k_n h (1 - nu)/2 + k_s h (1 + nu)/2
    # each); with Eqs. 12, 20 (alpha = 15/h) at nu = 0.2 these are E h^2/3 and E h^2/6, E h^2 per
    # column of the unbounded lattice. A 3 x 3 section keeps its 9 axial bonds but only 24 of
    # its 36 diagonals (the others lead out of the body): E_app = (9/3 + 24/6)/9 E = 7/9 E, a
    # strain 9/7 of the continuum's. The relaxed field is not uniform (corner, edge and centre
    # columns contract differently), which moves E_app off that estimate by a fraction of the
    # softening: at nu = 0.3 the estimate is 1 - 1/(2n), the cubes of test_engine_uniaxial
    # soften by 0.45/n, 10 % less. So 9/7 within 10 % of its 2/7.
    assert eps / (-P / E) == pytest.approx(9 / 7, abs=0.1 * 2 / 7)


def test_mass_scaling_on_and_off_give_the_same_static_answer():
    tol = 1e-6
    _, st1, h1, _ = bar((6, 6, 6), mass_scaling=True, tol=tol)
    _, st2, h2, _ = bar((6, 6, 6), mass_scaling=False, tol=tol)
    assert all(h1.converged) and all(h2.converged)
    assert h1.mass_scaling[0][1] > 1 and h2.mass_scaling[0] == (1.0, 1.0)
    # both are the same equilibrium, each relaxed to an unbalanced-force ratio below tol: the
    # displacement error of each is of order tol (measured differences 0.7 tol at tol = 1e-5
    # and 1.4 tol at 1e-8 on this cube), 10 tol bounds it
    diff = np.abs(st1.u - st2.u).max() / np.abs(st1.u).max()
    assert diff < 10 * tol


def test_cascade_of_bond_breakage_cuts_the_whole_section_without_nan():
    lat = cubic_box_lattice((8, 4, 4), H)
    us = 2e-4
    st = new_state(lat, ElasticMaterial(E, 0.2), 1000.0, EngineSettings(fracture=True, un_star_m=us))
    x = lat.x0[:, 0]
    xs = np.unique(x)
    xm = 0.5 * (xs[3] + xs[4])
    xi, xj = x[st.bond_i], x[st.bond_j]
    cross = (np.minimum(xi, xj) < xm) & (np.maximum(xi, xj) > xm)
    # a weak section with scattered strengths (breaks one after the other, each break loading
    # the rest), strong bonds elsewhere
    st.un_star[:] = 10 * us
    st.un_star[cross] = us * np.random.default_rng(0).uniform(0.5, 1.0, cross.sum())
    c = Conditions(lat)
    c.fix("x0")
    c.fix("x1")  # held in y, z too: the part beyond the cut stays put once it is free
    c.displacement_control("pull", "x1", 0)
    incs = [Increment(displacements_m={"pull": k * 0.5 * us}) for k in range(1, 12)]
    hist = ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-4, max_steps=5000),
                           measure_sets=["x1"], progress=False)
    broken = st.bond_state == BOND_BROKEN
    assert np.array_equal(broken, cross)  # all of the section, nothing else
    assert max(hist.broken) > 1  # more than one bond broke within one increment: a cascade
    for name in ("u", "v", "force", "stress", "bforce"):
        assert np.all(np.isfinite(getattr(st, name))), name
    pull = np.array(hist.reaction["x1"])[:, 0]
    # cut through: no load is carried (round-off of the relaxed free parts only)
    assert abs(pull[-1]) < 1e-4 * np.max(np.abs(pull))


@pytest.mark.parametrize("nu", [0.45, 0.49])
def test_paper_lattice_refuses_nu_above_its_limit(nu):
    lat = cubic_box_lattice((4, 4, 4), H)
    st = new_state(lat, ElasticMaterial(E, nu), 1000.0, EngineSettings(shear_model="paper"))
    c = Conditions(lat)
    c.fix("x0")
    with pytest.raises(InputError, match=f"nu = {nu} exceeds the paper lattice's stability limit {NU_STABLE_MAX}"):
        ex.quasi_static(st, c, [Increment()], progress=False)
    with pytest.raises(InputError, match="stability limit"):
        ex.dynamic(st, c, 10, progress=False)


@pytest.mark.parametrize("nu, model", [(NU_STABLE_MAX, "paper"), (0.49, "volumetric")])
def test_elastic_nu_at_the_limit_runs(nu, model):
    lat = cubic_box_lattice((4, 4, 4), H)
    st = new_state(lat, ElasticMaterial(E, nu), 1000.0, EngineSettings(shear_model=model))
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    c.pressure("z1", P)
    hist = ex.quasi_static(st, c, [Increment()], ex.QuasiStaticSettings(tol=1e-5, max_steps=50_000),
                           progress=False)
    assert all(hist.converged) and np.all(np.isfinite(st.u))


def dc_cube(material="I"):
    lat = cubic_box_lattice((5, 5, 5), 1e-3)
    st = new_state(lat, DCMaterial(TABLE1[material], DCSettings()), 2000.0, EngineSettings())
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    for n in "xyz":
        c.pressure(f"{n}1", 1.0, name=n)
    return lat, st, c


def test_dc_fitted_nu_above_one_half_is_capped_and_reported():
    # rockfill I of Table 1 at 300 kPa: Eq. 4 gives nu_t >= 0.5 (checked with the material
    # model itself); the cap engages, the run stays stable, the summary counts the capped
    lat, st, c = dc_cube("I")
    incs = [Increment(factors=dict(x=p, y=p, z=p)) for p in (100e3, 300e3)]
    incs += [Increment(factors=dict(z=p)) for p in (600e3, 900e3)]
    hist = ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-5, max_steps=20000), progress=False)
    assert all(hist.converged)
    s1, s3 = principal_material_kpa(st.stress_tensor())
    raw = tangent_moduli(s1, s3, TABLE1["I"], DCSettings(nu_cap=0.499, modified=False))
    assert np.count_nonzero(raw.flags & FLAG_NU_CAP) > st.n_particles // 2  # nu_t >= 0.499 there
    assert np.all(st.nu_t <= DCSettings().nu_cap) and np.all(np.isfinite(st.u))
    counts = run_summary(st)["dc_flag_counts"]
    assert counts[str(FLAG_NU_CAP)] == np.count_nonzero(st.dc_flags & FLAG_NU_CAP) > 0


def test_dc_with_zero_and_tensile_sigma3_engages_the_floor_without_nan():
    lat, st, c = dc_cube("I")
    assert np.all(st.dc_flags & FLAG_SIGMA3_FLOOR)  # at rest sigma3 = 0: floored from the start
    # axial compression with a lateral pull: sigma3 < 0 (tension) in the cube
    incs = [Increment(factors=dict(x=-0.05 * p, y=0.0, z=p)) for p in (20e3, 50e3)]
    hist = ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-5, max_steps=20000), progress=False)
    assert all(hist.converged)
    _, s3 = principal_material_kpa(st.stress_tensor())
    assert s3.min() < 0  # tensile somewhere
    tensile = s3 <= 0
    assert np.all(st.dc_flags[tensile] & FLAG_SIGMA3_FLOOR)
    assert np.all(np.isfinite(st.E_t)) and np.all(st.E_t > 0)
    for name in ("u", "v", "stress", "nu_t", "kn_p", "ks_p"):
        assert np.all(np.isfinite(getattr(st, name))), name


@pytest.mark.parametrize("quantity, array, label", [
    ("velocity", "v", "velocity of particle 17 is nan (component y)"),
    ("displacement", "u", "displacement of particle 17 is inf (component y)"),
])
def test_non_finite_state_stops_the_run_naming_step_increment_particle(quantity, array, label):
    lat, st, c = dc_cube("II")
    c.displacement_control("axial", "z1", 2)
    real = ex.advance
    calls = [0]

    def poisoned(s, n, *a, **k):
        out = real(s, n, *a, **k)
        calls[0] += 1
        # increment 1: 400 steps (ramp and relaxation, tol not reached); increment 2: its
        # 100-step ramp, then the second 50-step relaxation chunk ends at step 600
        if s.steps == 400 + 100 + 100:
            getattr(s, array)[17, 1] = np.nan if array == "v" else np.inf
        return out

    incs = [Increment(factors=dict(x=1e5, y=1e5, z=1e5), label="confine"),
            Increment(displacements_m={"axial": -1e-6}, label="layer 3")]
    ex.advance = poisoned
    try:
        with pytest.raises(FloatingPointError) as exc:
            ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-12, max_steps=400),
                            progress=False)
    finally:
        ex.advance = real
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg == f"step {st.steps}, increment 2 'layer 3': {label}"
    assert st.steps == 400 + 100 + 100  # found at the end of the chunk it appeared in


def cut_lattice():
    """A 5^3 node lattice whose corner cubes are cut: fractions from CUT_FRACTION_MIN (1e-3,
    the smallest the lattice keeps from a mesh) to 1, a few cubes left out entirely."""
    from dlsm.lattice import CUT_FRACTION_MIN, regular_lattice

    dims = (5, 5, 5)
    ijk = np.indices(dims, dtype=np.int64).reshape(3, -1).T
    frac = np.zeros(dims)
    o = np.indices((4, 4, 4)).sum(axis=0)  # cubes beyond the plane i + j + k = 6 are cut
    frac[:4, :4, :4] = np.clip(1.0 - 0.2 * (o - 5), 0.0, 1.0)
    frac[frac < CUT_FRACTION_MIN] = 0.0
    frac[3, 3, 2] = CUT_FRACTION_MIN
    return regular_lattice(ijk, dims, np.zeros(3), H, boundary="cells", fraction=frac)


def test_cut_cubes_of_small_fraction_keep_the_lattice_stable():
    # every term stays positive semi-definite when cubes carry fractions down to 1e-3: the
    # free lattice's linearised stiffness has the 6 rigid modes and no negative eigenvalue,
    # at nu 0.45 (the per-cube volumetric energy carries most of the bulk stiffness)
    from dlsm import operations as ops

    lat = cut_lattice()
    from dlsm.lattice import CUT_FRACTION_MIN

    assert lat.cell_fraction.min() == pytest.approx(CUT_FRACTION_MIN) and lat.cell_fraction.max() == 1.0
    st = new_state(lat, ElasticMaterial(E, 0.45), 1000.0, EngineSettings(form="total"))
    K = ops.dense_stiffness(st)
    lam = np.linalg.eigvalsh(0.5 * (K + K.T))
    assert np.abs(K - K.T).max() < 1e-12 * np.abs(K).max()  # k_s = 0 above 1/4: an energy
    assert lam[0] > -1e-12 * lam[-1]
    assert lam[5] < 1e-12 * lam[-1] < lam[6]


def test_cut_cubes_vibrate_stably_at_0_9_of_the_critical_step():
    # the critical step's bound scales with the fractions as the masses do: an undamped cut
    # lattice with random velocities keeps its energy bounded at 0.9 of it
    lat = cut_lattice()
    st = new_state(lat, ElasticMaterial(E, 0.45), 1000.0, EngineSettings(chi=0.0, dt_safety=0.9))
    st.v[:] = np.random.default_rng(1).normal(scale=1e-3, size=st.v.shape)
    ex.set_time_step(st)
    assert_energy_bounded(st, lat)
