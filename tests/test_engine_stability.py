"""Stability of the lattice in nu: the volumetric model (the default) for any 0 <= nu < 0.5,
under stiffness contrast and with broken bonds, and the paper's lattice (shear_model "paper")
only up to its measured limits.

The linearised stiffness K = -dF/du may be non-symmetric (the shear spring acts on the bond share
of the least-squares strain), so stability is read from its eigenvalues: a damped (quasi-static)
run converges while every non-rigid eigenvalue has a positive real part; an undamped run stays
bounded only while they are also real. The volumetric model's terms are each positive
semi-definite (normal springs, k_s >= 0 shear springs, the volumetric energy), so contrast and
breakage remove stiffness but cannot make it indefinite. Measured limits of the paper's
lattice: docs/measurements.md, lattice stability.
"""

import numpy as np
import pytest

from dlsm import measure
from dlsm.bonds import BOND_BROKEN
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1, DCSettings
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.operations import dense_stiffness, internal_force
from dlsm.solvers import explicit as ex
from dlsm.solvers import implicit as im
from dlsm.solvers.run import Increment
from dlsm.springs import particle_constants
from dlsm.state import NU_DYNAMIC_MAX, NU_STABLE_MAX, EngineSettings, new_state

# a non-rigid eigenvalue counts as positive above this fraction of the largest: the rigid
# modes' eigenvalues are round-off of the assembly, ~1e-16 of the largest
ROUND_OFF = 1e-12


def spectrum(nu: float, n: int = 6, model: str = "paper"):
    lat = cubic_box_lattice((n, n, n), 1.0)
    st = new_state(lat, ElasticMaterial(1.0, nu), 1.0, EngineSettings(form="total", shear_model=model))
    lam = np.linalg.eigvals(dense_stiffness(st)) / st.kn_p[0]
    rigid = np.argsort(np.abs(lam))[:6]  # 3 translations + 3 rotations give zero force
    assert np.max(np.abs(lam[rigid])) < 1e-8
    return np.delete(lam, rigid)


def test_stiffness_is_not_symmetric_but_force_is_rotation_free():
    lat = cubic_box_lattice((4, 4, 4), 1.0)
    st = new_state(lat, ElasticMaterial(1.0, 0.2), 1.0, EngineSettings(form="total"))
    K = dense_stiffness(st)
    # k_s > 0: the shear term's asymmetry is of the order k_s / k_n (1/6 at nu = 0.2) times the
    # least-squares weights' spread over a cluster: percent level, far above round-off (1e-16)
    asym = np.max(np.abs(K - K.T)) / np.max(np.abs(K))
    assert 1e-3 < asym < 0.05
    w = np.cross(np.array([0.3, -0.2, 0.5]), lat.x0)  # infinitesimal rotation: no bond strain
    assert np.max(np.abs(internal_force(st, w))) < 1e-12 * st.kn_p[0]


@pytest.mark.parametrize("nu", [0.0, 0.3, NU_STABLE_MAX - 0.01, NU_STABLE_MAX])
def test_paper_lattice_statically_stable_up_to_its_limit(nu):
    lam = spectrum(nu)
    assert lam.real.min() > 1e-3  # the softest mode of a free 6^3 cube, in units of k_n


def test_paper_lattice_unstable_beyond_its_limit():
    lam = spectrum(NU_STABLE_MAX + 0.02)
    assert lam.real.min() < 0


def test_paper_lattice_real_spectrum_for_dynamics_below_its_dynamic_limit():
    lam = spectrum(NU_DYNAMIC_MAX)
    assert np.max(np.abs(lam.imag)) < 1e-6  # only round-off: undamped motion stays bounded
    lam = spectrum(0.40)
    assert np.max(np.abs(lam.imag)) > 1e-3  # flutter pairs: an undamped run grows slowly


def contrast_lattice(nu: float, contrast: float, broken: float, seed: int, n: int = 5):
    """A free n^3 lattice whose particles' E is spread log-uniformly over ``contrast`` (as the
    DC tangent spreads near failure), with a fraction ``broken`` of its bonds broken at
    random; the volumetric model."""
    lat = cubic_box_lattice((n, n, n), 1.0)
    st = new_state(lat, ElasticMaterial(1.0, nu), 1.0, EngineSettings(form="total"))
    rng = np.random.default_rng(seed)
    E = contrast ** rng.random(lat.n_particles)
    for i, e in enumerate(E):
        st.kn_p[i], st.ks_p[i], st.kv_p[i] = particle_constants(e, nu, st.alpha3d, True)
    st.bond_state[rng.random(lat.n_bonds) < broken] = BOND_BROKEN
    st.refresh_geometry()
    return st


@pytest.mark.parametrize("nu", [0.45, 0.49])
@pytest.mark.parametrize("broken", [0.0, 0.2])
def test_volumetric_model_stable_under_contrast_1000_and_breakage(nu, broken):
    for seed in (0, 1):
        st = contrast_lattice(nu, 1.0e3, broken, seed)
        lam = np.linalg.eigvals(dense_stiffness(st))
        scale = np.abs(lam).max()
        # every mode's real part is >= 0 (no growth); rigid and floppy modes (particles that
        # lost enough bonds) are zero to round-off, none is negative
        assert lam.real.min() > -ROUND_OFF * scale
        # above nu = 1/4 the pair springs have k_s = 0: K is the Hessian of an energy,
        # symmetric, and its non-rigid intact spectrum is strictly positive
        nonzero = np.sort(lam.real)[6:]
        if broken == 0.0:
            assert nonzero.min() > ROUND_OFF * scale


def test_paper_lattice_unstable_under_the_same_contrast():
    # the same lattice in the paper's model (k_s < 0 above nu = 1/4): negative real parts
    st = contrast_lattice(0.45, 1.0e3, 0.0, 0)
    paper = new_state(st.lattice, ElasticMaterial(1.0, 0.45), 1.0,
                      EngineSettings(form="total", shear_model="paper"))
    rng = np.random.default_rng(0)
    E = 1.0e3 ** rng.random(st.n_particles)
    for i, e in enumerate(E):
        paper.kn_p[i], paper.ks_p[i], _ = particle_constants(e, 0.45, paper.alpha3d, False)
    lam = np.linalg.eigvals(dense_stiffness(paper))
    assert lam.real.min() < -1e-6 * np.abs(lam).max()


def dc_cube(solver: str, shear_model: str = "volumetric"):
    """A 6^3 rockfill-I cube consolidated to 300 kPa and sheared by axial displacement to
    15 % (past the peak: its particles reach failure, E_t falls 1e4-fold), nu capped at 0.49."""
    lat = cubic_box_lattice((6, 6, 6), 1.0e-3)
    st = new_state(lat, DCMaterial(TABLE1["I"], DCSettings()), 2000.0,
                   EngineSettings(shear_model=shear_model))
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    for name in "xyz":
        c.pressure(f"{name}1", 1.0, name=name)
    c.displacement_control("axial", "z1", 2)
    consolidation = [Increment(factors=dict(x=p, y=p, z=p)) for p in (30e3, 100e3, 300e3)]
    L = measure.effective_length(lat, 2)
    shear = [Increment(factors=dict(z=0.0), displacements_m={"axial": -e * L})
             for e in 0.15 * (np.arange(1, 13) / 12) ** 1.5]

    def run(incs):
        if solver == "explicit":
            qs = ex.QuasiStaticSettings(tol=1e-4, max_steps=8000, ramp_steps=ex.ramp_for(lat))
            return ex.quasi_static(st, c, incs, qs, progress=False)
        return im.quasi_static(st, c, incs, im.ImplicitSettings(tol=1e-4), progress=False)

    h1 = run(consolidation)
    nu_consolidated = float(st.nu_t.max())
    h2 = run(shear)
    return st, h1.converged + h2.converged, nu_consolidated


@pytest.mark.parametrize("solver", ["explicit", "implicit"])
def test_duncan_chang_cube_to_failure_at_nu_049_without_growth(solver):
    st, converged, nu_consolidated = dc_cube(solver)
    assert all(converged) and np.all(np.isfinite(st.u))
    # the cap is reached under 300 kPa (rockfill I: Eq. 4 gives nu_t > 0.5; Eq. 10 then
    # blends in nu* by 6.5e-8 at E_t = E_i), and Eq. 10 brings nu towards nu* = 0.42 at failure
    assert nu_consolidated == pytest.approx(0.49, abs=1e-6)
    assert st.nu_t.min() < 0.45
    # past failure: the stiffest and softest particles differ by the DC range itself
    assert st.E_t.max() / st.E_t.min() > 100
    # no growth: every particle's displacement stays of the order of the applied 15 % shortening
    assert np.abs(st.u).max() < 0.15 * 6e-3


def test_paper_lattice_cube_at_the_same_nu_does_not_run():
    # explicitly: a non-finite state (flutter/divergence) or a relaxation that cannot converge
    try:
        _, converged, _ = dc_cube("explicit", "paper")
        ok = all(converged)
    except FloatingPointError:
        ok = False
    assert not ok


def _broken_cube(model: str):
    """A 6^3 elastic cube at nu 0.42 with 20 % of its bonds broken at random (seed 0), rollers
    on three faces, 1 MPa on x1."""
    lat = cubic_box_lattice((6, 6, 6), 1e-3)
    st = new_state(lat, ElasticMaterial(30e9, 0.42), 2450.0, EngineSettings(shear_model=model))
    st.bond_state[np.random.default_rng(0).random(lat.n_bonds) < 0.2] = BOND_BROKEN
    st.refresh_geometry()
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    c.pressure("x1", 1e6)
    return st, c


def test_implicit_solver_refuses_the_indefinite_paper_lattice():
    # The paper's lattice with k_s < 0 (nu 0.42) and broken bonds turns indefinite (this seed:
    # negative curvature), which GMRES and LU solve as readily as a stable one; the solution is
    # refused, not returned. The volumetric lattice solves the same cube.
    st, c = _broken_cube("paper")
    with pytest.raises(FloatingPointError, match="indefinite"):
        im.quasi_static(st, c, [Increment()], im.ImplicitSettings(tol=1e-9), progress=False)
    st, c = _broken_cube("volumetric")
    assert all(im.quasi_static(st, c, [Increment()], im.ImplicitSettings(tol=1e-9), progress=False).converged)
    # the paper's lattice with uniform stiffness at nu = 0.3 (stable) solves as before
    lat = cubic_box_lattice((5, 5, 5), 1e-3)
    st = new_state(lat, ElasticMaterial(30e9, 0.3), 2450.0, EngineSettings(shear_model="paper"))
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    c.pressure("x1", 1e6)
    hist = im.quasi_static(st, c, [Increment()], im.ImplicitSettings(tol=1e-9), progress=False)
    assert all(hist.converged)
