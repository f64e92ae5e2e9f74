"""Duncan-Chang DLSM: the per-particle tangent update and a drained triaxial test on a small
cube against the material-point integration (dlsm.material.driver)."""

import numpy as np

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.driver import predict_curves
from dlsm.material.duncan_chang import TABLE1, DCSettings, principal_material_kpa, tangent_moduli
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial
from dlsm.operations import update_stress_and_tangent
from dlsm.solvers.run import Increment
from dlsm.kernels import diagnostics

# the model as the paper uses it (Eq. 10, nu* = 0.42, cap 0.49): the volumetric lattice carries it
SETTINGS = DCSettings()


def cube(n, material):
    lat = cubic_box_lattice((n, n, n), 1.0e-3)
    st = new_state(lat, DCMaterial(TABLE1[material], SETTINGS), 2000.0, EngineSettings())
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    for axis, name in enumerate("xyz"):
        c.pressure(f"{name}1", 1.0, name=name)  # 1 Pa, scaled by the increments' factors
    return lat, st, c


def test_particle_tangent_matches_the_material_model():
    lat, st, c = cube(6, "I")
    incs = [Increment(factors=dict(x=p, y=p, z=p)) for p in (50e3, 100e3, 200e3)]
    incs += [Increment(factors=dict(z=p)) for p in (300e3, 400e3, 500e3)]
    hist = ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-4, max_steps=5000),
                           progress=False)
    assert all(hist.converged)
    update_stress_and_tangent(st, dc=True)  # the engine's DC update at the equilibrium reached
    s1, s3 = principal_material_kpa(st.stress_tensor())
    ref = tangent_moduli(s1, s3, TABLE1["I"], SETTINGS)
    # the kernel's update ran with these very stresses: the same numbers, up to the
    # closed-form vs LAPACK eigenvalues (1e-9 relative), at every interior particle; a surface
    # particle has the mean of its interior neighbours' (dlsm.surface.surface_tangent)
    t = st.surface
    inner = t.code == 0
    assert inner.sum() == 4 ** 3
    assert np.allclose(st.E_t[inner], ref.E_t_kpa[inner] * 1e3, rtol=1e-9, atol=0)
    assert np.allclose(st.nu_t[inner], ref.nu_t[inner], rtol=1e-9, atol=1e-12)
    for name, own in (("E_t", ref.E_t_kpa * 1e3), ("nu_t", ref.nu_t)):
        mean = np.bincount(t.inner_row, weights=own[t.inner_col]) / t.inner_count
        assert np.allclose(getattr(st, name)[t.tangent_to], mean, rtol=1e-9, atol=1e-12), name
    assert t.tangent_to.size == 6 ** 3 - 4 ** 3 - 8  # every surface particle but the corners
    assert np.ptp(st.E_t) > 0.1 * np.max(st.E_t)  # the stiffness did vary over the cube


def triaxial_q_error(n: int) -> float:
    """Largest relative error of q against the material point of an n^3 drained cube
    (rockfill II, 300 kPa, 10 increments to 0.4 % axial strain)."""
    sigma3 = 300.0
    lat, st, c = cube(n, "II")
    incs = [Increment(factors=dict(x=p, y=p, z=p)) for p in (100e3, 200e3, 300e3)]
    qs = ex.QuasiStaticSettings(tol=1e-5, max_steps=8000)
    ex.quasi_static(st, c, incs, qs, progress=False)
    # shear: axial face z1 under displacement control, lateral pressure kept
    c.displacement_control("axial", "z1", 2)
    Lz = measure.effective_length(lat, 2)
    z0 = st.u[lat.sets["z1"], 2].mean() - st.u[lat.sets["z0"], 2].mean()
    eps = np.linspace(0.0004, 0.004, 10)
    incs = [Increment(factors=dict(z=0.0), displacements_m={"axial": z0 - e * Lz}) for e in eps]
    hist = ex.quasi_static(st, c, incs, qs, measure_sets=["z1"], progress=False)
    assert all(hist.converged)
    sigma_a = -np.array(hist.reaction["z1"])[:, 2] / measure.face_area(lat, "z1") / 1e3  # kPa
    q = sigma_a - sigma3
    ref = predict_curves(TABLE1["II"], sigma3, settings=SETTINGS, eps_axial=np.r_[0.0, eps])
    # At n = 8 the lattice's boundary layer makes the elastic cube 0.45/n = 5.6 % too soft
    # (test_engine_uniaxial), and each increment uses the tangent at its start (first order in
    # the increment, stiff-biased); the two errors have opposite signs and each is below 6 %.
    # Measured with 10 increments: within 0.6 % (the increments' error grows with their size:
    # 3 increments to the same strain were 7 % stiff).
    return float(np.max(np.abs(q / ref.q_kpa[1:] - 1.0)))


def test_drained_triaxial_converges_to_the_material_point_curve():
    # The cube's error is the lattice's boundary layer: its surface particles (half a face
    # particle's volumetric traction rests on the second layer, the pair springs lack bonds)
    # follow another stress path than the homogeneous one, a share ~1/n of the cube; the
    # increments' error (trapezoidal, second order) is far smaller. With the surface
    # particles' tangent from their interior neighbours the error falls more slowly than 1/n
    # (measured 0.137 / 0.113 / 0.096 / 0.071 at n = 4 / 6 / 8 / 12, order ~0.7: at n = 4 the
    # 56 surface particles take the tangent of 8 interior ones): it must fall, and at n = 8
    # stay far from the stress path's own scale.
    e4, e8 = triaxial_q_error(4), triaxial_q_error(8)
    assert e8 < 0.8 * e4  # (4/8)^0.7 = 0.62, with room for the relaxation tolerance
    assert e8 < 0.15


def test_closed_form_principal_stresses_match_the_contract_conversion():

    rng = np.random.default_rng(3)
    s = rng.normal(scale=3e5, size=(2000, 6))
    s[:200, 3:] = 0.0  # diagonal tensors
    s[200:300, :3] = -2e5  # equal diagonal, small shear: near-double roots
    s[200:300, 3:] *= 1e-6
    s[300:310] = np.array([-1e5, -1e5, -1e5, 0, 0, 0])  # hydrostatic
    a, b = np.zeros(len(s)), np.zeros(len(s))
    diagnostics.principal_stresses_kpa(s, a, b)
    full = np.stack([np.stack([s[:, 0], s[:, 3], s[:, 5]], -1), np.stack([s[:, 3], s[:, 1], s[:, 4]], -1),
                     np.stack([s[:, 5], s[:, 4], s[:, 2]], -1)], -2)
    ra, rb = principal_material_kpa(full)
    scale = np.abs(s).max(axis=1) / 1000.0
    # trigonometric closed form vs LAPACK: round-off of the cubic's coefficients, ~1e-12
    assert np.all(np.abs(a - ra) <= 1e-9 * scale) and np.all(np.abs(b - rb) <= 1e-9 * scale)
    assert np.all(a >= b)
