"""The implicit quasi-static solver (dlsm.solvers.implicit) against the explicit engine: its
stiffness is the Jacobian of the explicit force function, and both drivers reach the same static
answers (elastic, Duncan-Chang, staged placement)."""

import numpy as np
import pytest

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1, DCSettings
from dlsm.solvers import explicit as ex
from dlsm.solvers import implicit as im
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.solvers.run import Increment
from dlsm.operations import dense_stiffness
from dlsm.operations import internal_force
from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN

E_PA, NU = 30.0e9, 0.3


def _rough_state(seed=0):
    """A 5 x 4 x 6 box (free surfaces, edges, corners) at nu = 0.3 with DC-like particle
    stiffness contrast, some bonds broken and the top layer not placed yet."""
    lat = cubic_box_lattice((5, 4, 6), 2.0e-3)
    active = lat.x0[:, 2] < lat.x0[:, 2].max() - 1e-9
    st = new_state(lat, ElasticMaterial(E_PA, NU), 2450.0, EngineSettings(), active=active)
    rng = np.random.default_rng(seed)
    st.kn_p *= rng.uniform(0.3, 3.0, st.n_particles)
    st.ks_p *= rng.uniform(0.3, 3.0, st.n_particles)
    live = np.flatnonzero(st.bond_state == BOND_ACTIVE)
    st.bond_state[rng.choice(live, 60, replace=False)] = BOND_BROKEN
    st.refresh_geometry()
    return st


def test_stiffness_is_the_jacobian_of_the_explicit_force():
    st = _rough_state()
    assert np.any(~st.active) and st.n_broken() == 60
    K = im.stiffness_matrix(st)
    rng = np.random.default_rng(1)
    for _ in range(3):
        u = rng.normal(scale=1e-6, size=(st.n_particles, 3))
        f = internal_force(st, u)
        # f_int is linear in u: K u = -f_int(u) up to the round-off of sums of ~100 terms
        assert np.max(np.abs(K @ u.ravel() + f.ravel())) <= 1e-12 * np.max(np.abs(f))
    # and column by column: the explicit engine's own dense probing of unit displacements
    Kd = dense_stiffness(st)
    assert np.max(np.abs(K.toarray() - Kd)) <= 1e-12 * np.max(np.abs(Kd))


def test_eliminated_rows_and_columns():
    st = _rough_state(2)
    fixed = im.solver_fixed(st)
    fixed[:5, 0] = True
    K = im.stiffness_matrix(st).toarray()
    A = im.stiffness_matrix(st, fixed).toarray()  # unit diagonal on eliminated rows
    f = fixed.ravel()
    assert np.array_equal(A[np.ix_(~f, ~f)], K[np.ix_(~f, ~f)])
    assert np.array_equal(A[np.ix_(f, f)], np.eye(f.sum()))
    assert not np.any(A[np.ix_(~f, f)]) and not np.any(A[np.ix_(f, ~f)])


def test_stiffness_is_not_symmetric_where_shear_springs_act():
    lat = cubic_box_lattice((6, 6, 6), 2.0e-3)
    # nu = 0.2: k_s > 0, the shear term acts on the bond-averaged strain (Eqs. 18-19), not on the
    # two particles' displacements: K is not symmetric (~2 %, docs/measurements.md); a symmetric
    # K would give round-off, ~1e-16. CG would be wrong, hence GMRES.
    st = new_state(lat, ElasticMaterial(E_PA, 0.2), 2450.0, EngineSettings())
    K = im.stiffness_matrix(st).toarray()
    assert np.linalg.norm(K - K.T) / np.linalg.norm(K) > 0.005
    # nu = 0.3 in the volumetric model: k_s = 0, normal springs plus the volumetric energy,
    # both derived from an energy: K is symmetric to round-off
    st = new_state(lat, ElasticMaterial(E_PA, NU), 2450.0, EngineSettings())
    K = im.stiffness_matrix(st).toarray()
    assert np.linalg.norm(K - K.T) / np.linalg.norm(K) < 1e-13
    # the asymmetry is the shear term's: with k_s = 0 (nu = 0.25, Eq. 20) K is symmetric
    st25 = new_state(lat, ElasticMaterial(E_PA, 0.25), 2450.0, EngineSettings())
    K25 = im.stiffness_matrix(st25).toarray()
    assert np.linalg.norm(K25 - K25.T) <= 1e-12 * np.linalg.norm(K25)


def _patch_cube(n=6):
    lat = cubic_box_lattice((n, n, n), 0.02 / n)
    st = new_state(lat, ElasticMaterial(E_PA, NU), 2450.0, EngineSettings())
    cond = Conditions(lat)
    for a in range(3):
        cond.roller(measure.face_pair(a)[0], a)
    cond.pressure("x1", 1.0e6)
    cond.traction("y1", (0.0, 0.0, 2.0e5))  # and some shear
    return st, cond


def _explicit_u(make, increments, tol):
    st, cond = make()
    hist = ex.quasi_static(st, cond, increments(), ex.QuasiStaticSettings(tol=tol, max_steps=400_000),
                           progress=False)
    assert all(hist.converged)
    return st.u.copy()


def _implicit_u(make, increments, settings=im.ImplicitSettings()):
    st, cond = make()
    hist = im.quasi_static(st, cond, increments(), settings, progress=False)
    assert all(hist.converged)
    return st.u.copy()


def _relaxation_check(make, increments, tol=1e-5):
    """The implicit answer lies closer to a 10^4x tighter explicit relaxation than the explicit
    run at ``tol`` does, by a decade: relaxation converges geometrically, so the run at
    tol/10^4 is far closer to the static answer than the one at tol, and an exact implicit
    solve differs from it by a small fraction of the explicit run's own relaxation error.
    (Not tol/100: where the unbalanced-ratio check stops is not proportional to tol; on the
    staged column tol/100 came only 3.3x closer, tol/10^4 83x, and the implicit answer lay
    5e-12 m from a tol = 1e-11 run, against 1.2e-8 m for tol = 1e-5.)"""
    u_tol = _explicit_u(make, increments, tol)
    u_fine = _explicit_u(make, increments, tol / 1e4)
    u_im = _implicit_u(make, increments)
    e_explicit = np.max(np.abs(u_tol - u_fine))
    assert e_explicit > 0
    assert np.max(np.abs(u_im - u_fine)) < 0.1 * e_explicit


def test_elastic_cube_same_static_answer():
    _relaxation_check(_patch_cube, lambda: [Increment(label="load")])


def _layered_column(staged=True):
    """3 x 3 x 6 elastic column built in three 2-particle layers under gravity, base fixed
    (``staged``: only the bottom layer placed at the start)."""
    lat = cubic_box_lattice((3, 3, 6), 1.0)
    k = np.round(lat.x0[:, 2] - 0.5).astype(int) // 2
    for layer in range(3):
        lat.sets[f"L{layer}"] = np.flatnonzero(k == layer)
    st = new_state(lat, ElasticMaterial(100e6, NU), 2000.0, EngineSettings(),
                   active=(k == 0) if staged else None)
    cond = Conditions(lat)
    cond.fix("z0")
    cond.gravity()
    return st, cond


def test_staged_column_same_static_answer():
    incs = lambda: ([Increment(factors={"gravity": 1.0}, label="L0")]  # noqa: E731
                    + [Increment(activate=[f"L{k}"], label=f"L{k}") for k in (1, 2)])
    _relaxation_check(_layered_column, incs)
    # staged is not monolithic: later layers do not load the earlier ones' displacements
    st, cond = _layered_column()
    im.quasi_static(st, cond, incs(), progress=False)
    top = st.lattice.sets["L2"]
    assert np.all(st.u[top, 2] < 0)
    st1, cond1 = _layered_column(staged=False)
    im.quasi_static(st1, cond1, [Increment(factors={"gravity": 1.0})], progress=False)
    # the top settles less when placed last (its u counts from placement): a 1-D bar of three
    # layers t under self-weight w settles 4.5 w t^2/EA at the top when built at once, and
    # 2.5 w t^2/EA (the last layer's weight on the column below it, plus its own) when the
    # top layer is placed last: ratio 5/9. Measured 0.59 on the 3x3x6 lattice (lateral
    # expansion, boundary layer); the band is the 1-D value +- 0.1.
    ratio = np.mean(st.u[top, 2]) / np.mean(st1.u[top, 2])
    assert 5 / 9 - 0.1 < ratio < 5 / 9 + 0.1


DC = DCSettings(nu_cap=0.25)


def _dc_cube():
    lat = cubic_box_lattice((6, 6, 6), 1.0e-3)
    st = new_state(lat, DCMaterial(TABLE1["I"], DC), 2000.0, EngineSettings())
    cond = Conditions(lat)
    for a in range(3):
        cond.roller(measure.face_pair(a)[0], a)
    for name in "xyz":
        cond.pressure(f"{name}1", 1.0, name=name)  # 1 Pa, scaled by the factors
    return st, cond


def _dc_increments(m):
    """Isotropic 50 -> 200 kPa, then axial to 400 kPa: each leg in m equal sub-increments."""
    legs = [(p, p, p) for p in (50e3, 100e3, 200e3)] + [(200e3, 200e3, p) for p in (300e3, 400e3)]
    out, prev = [], np.zeros(3)
    for q in map(np.array, legs):
        out += [Increment(factors=dict(zip("xyz", prev + (q - prev) * s / m))) for s in range(1, m + 1)]
        prev = q
    return lambda: out


def test_dc_cube_same_static_answer():
    """Duncan-Chang is path dependent (hypoelastic): both drivers take each increment with
    Heun's trapezoidal tangent (a fixed tangent per solve or relaxation: the static answer of a
    linear problem), so at the same increments they give the same answer to the relaxation
    tolerance, and both converge at second order in the increment; forward Euler is first
    order."""
    u_ex1 = _explicit_u(_dc_cube, _dc_increments(1), 1e-6)
    u_im1 = _implicit_u(_dc_cube, _dc_increments(1))
    u_im4 = _implicit_u(_dc_cube, _dc_increments(4))
    scale = np.max(np.abs(u_im4))
    d = lambda a, b: np.max(np.abs(a - b)) / scale  # noqa: E731
    # the same increments, the same tangents: the relaxation's tolerance (1e-6 of the forces)
    # leaves ~1e-5 of u; the increments' own error is far larger
    assert d(u_ex1, u_im1) < 1e-4 < d(u_im1, u_im4)
    # second against first order: forward Euler's error with these increments is several
    # times the trapezoidal scheme's
    u_eu1 = _implicit_u(_dc_cube, _dc_increments(1), im.ImplicitSettings(scheme="euler"))
    assert d(u_eu1, u_im4) > 5 * d(u_im1, u_im4)


def test_gmres_path_matches_the_direct_solve():
    """Above direct_below unknowns GMRES + GAMG solves; its answer is the LU one to the Krylov
    tolerance (1e-9 on the residual; K's condition number ~1e3 at this size)."""
    pytest.importorskip("petsc4py")
    st, cond = _patch_cube(8)
    cond.apply(st)
    out = []
    for direct_below in (10**9, 0):
        s = st if direct_below else _patch_cube(8)[0]
        if not direct_below:
            cond.apply(s)
        system = im.LinearSystem(im.LinearSystemSettings(direct_below=direct_below))
        step = im.equilibrium_step(s, None, 1e-9, system)
        system.close()
        out.append((s.u.copy(), step))
    (u_lu, s_lu), (u_kr, s_kr) = out
    assert s_kr.iterations > 1 and s_lu.iterations == 1
    assert np.max(np.abs(u_kr - u_lu)) <= 1e-5 * np.max(np.abs(u_lu))
