"""The volumetric model (dlsm.springs): its force is the gradient of 1/2 K_v V' eps_v^2 (per
particle, the paper's lattice) or of 1/2 K_c h^3 div_c^2 (per cube, the node lattice), its
Jacobian is what the implicit solver assembles, it balances the total force, and with the pair
springs it carries the particle's shear and bulk moduli; the node lattice carries them exactly."""

import numpy as np
import pytest

from dlsm import measure
from dlsm import operations as ops
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.models import ElasticMaterial
from dlsm.solvers import implicit as im
from dlsm.solvers.run import Increment
from dlsm.state import EngineSettings, new_state


BOUNDARIES = ["paper", "cells"]


def random_state(nu=0.45, seed=1, boundary="paper"):
    """A 4 x 3 x 3 total-form state with K_v spread tenfold over its particles."""
    lat = cubic_box_lattice((4, 3, 3), 0.01, boundary=boundary)
    st = new_state(lat, ElasticMaterial(1e7, nu), 1000.0, EngineSettings(form="total"))
    rng = np.random.default_rng(seed)
    st.kv_p[:] *= 1.0 + 9.0 * rng.random(lat.n_particles)
    return st, rng


def cube_divergence(lat, u):
    """(C,) the trilinear divergence at each cube's centre, 1/(4h) sum_a s_a . u_a."""
    s = np.array(list(np.ndindex(2, 2, 2))) * 2.0 - 1.0
    return np.einsum("cad,ad->c", u[lat.cells], s) / (4.0 * lat.spacing)


@pytest.mark.parametrize("boundary", BOUNDARIES)
def test_force_is_the_gradient_of_the_volumetric_energy(boundary):
    st, rng = random_state(boundary=boundary)
    st.kn_p[:] = 0.0  # the volumetric term alone
    st.ks_p[:] = 0.0
    lat = st.lattice

    def energy(u):
        if boundary == "cells":
            kc = st.kv_p[lat.cells].mean(axis=1)
            return 0.5 * np.sum(kc * lat.spacing ** 3 * cube_divergence(lat, u) ** 2)
        eps = ops.local_strain(st, u, np.zeros_like(st.strain))
        return 0.5 * np.sum(st.kv_p * st.volume * (eps[:, 0] + eps[:, 1] + eps[:, 2]) ** 2)

    u = rng.normal(size=(st.n_particles, 3)) * 1e-4
    f = ops.internal_force(st, u).copy()
    grad = np.zeros_like(u)
    e = 1e-7  # W is quadratic: central differences are exact up to round-off (~1e-16 W / e)
    for i in range(st.n_particles):
        for c in range(3):
            up, um = u.copy(), u.copy()
            up[i, c] += e
            um[i, c] -= e
            grad[i, c] = (energy(up) - energy(um)) / (2 * e)
    assert np.max(np.abs(f + grad)) < 1e-8 * np.max(np.abs(grad))


@pytest.mark.parametrize("boundary", BOUNDARIES)
def test_assembled_stiffness_is_the_jacobian_and_symmetric(boundary):
    st, _ = random_state(boundary=boundary)
    K = im.stiffness_matrix(st).toarray()
    Kd = ops.dense_stiffness(st)  # probes internal_force: the explicit force function
    assert np.max(np.abs(K - Kd)) < 1e-12 * np.max(np.abs(Kd))
    # above nu = 1/4: normal springs (k_s = 0) plus an energy: symmetric to round-off
    assert np.max(np.abs(Kd - Kd.T)) < 1e-12 * np.max(np.abs(Kd))
    lam = np.linalg.eigvalsh(0.5 * (Kd + Kd.T))
    assert lam[:6].max() < 1e-12 * lam[-1] < lam[6]  # 6 rigid modes, the rest positive


@pytest.mark.parametrize("boundary", BOUNDARIES)
@pytest.mark.parametrize("nu", [0.25, 0.45])
def test_total_force_balances_the_weight(nu, boundary):
    # every term is a function of relative displacements only: its forces sum to zero, so the
    # support reaction is the weight to the solve's tolerance (1e-10)
    lat = cubic_box_lattice((4, 4, 8), 0.25, boundary=boundary)
    st = new_state(lat, ElasticMaterial(5e7, nu), 2000.0, EngineSettings())
    c = Conditions(lat)
    c.fix("z0")
    c.gravity(9.81)
    h = im.quasi_static(st, c, [Increment()], im.ImplicitSettings(tol=1e-10),
                        measure_sets=["z0"], progress=False)
    weight = 2000.0 * lat.volume.sum() * 9.81
    assert h.reaction["z0"][-1][2] == pytest.approx(weight, rel=1e-8)


@pytest.mark.parametrize("boundary", BOUNDARIES)
@pytest.mark.parametrize("nu", [0.2, 0.3, 0.45, 0.49])
def test_uniform_strain_reads_the_continuum_stress_everywhere(nu, boundary):
    # pair springs + surface share + P: an affine displacement reads lambda tr(eps) I + 2 G eps
    # at every particle, surface ones included (the read-out is exact for uniform strain)
    lat = cubic_box_lattice((5, 5, 5), 0.01, boundary=boundary)
    E = 1e7
    st = new_state(lat, ElasticMaterial(E, nu), 1000.0, EngineSettings(form="total"))
    eps = np.array([[1.0, 0.3, -0.2], [0.3, -0.5, 0.1], [-0.2, 0.1, 0.4]]) * 1e-4
    st.u[:] = lat.x0 @ eps.T
    from dlsm.solvers import explicit as ex

    ex.advance(st, 1)  # the total form recomputes every bond, the surface share and P from u
    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))
    sig = lam * np.trace(eps) * np.eye(3) + 2 * mu * eps
    S = st.stress_tensor()
    assert np.max(np.abs(S - sig)) < 1e-10 * np.max(np.abs(sig))


def test_uniaxial_cube_nu_is_carried_to_the_lattice():
    # the apparent Poisson ratio of a 10^3 cube under uniaxial stress, measured as the paper
    # measures it (Eqs. 28-30): the lattice's boundary layer moves it by O(1/n), as it moves the
    # paper's lattice's at nu = 0.3 by 0.0085 at n = 10 (docs/measurements.md): within 0.01 of
    # the input at nu = 0.49, a ratio the paper's lattice cannot run at all
    lat = cubic_box_lattice((10, 10, 10), 1e-3)
    st = new_state(lat, ElasticMaterial(30e9, 0.49), 2450.0, EngineSettings())
    c = Conditions(lat)
    for a in range(3):
        c.roller(measure.face_pair(a)[0], a)
    c.pressure("x1", 1e6)
    im.quasi_static(st, c, [Increment()], im.ImplicitSettings(tol=1e-9), progress=False)
    e = measure.face_strains(lat, st.u)
    assert -e[1] / e[0] == pytest.approx(0.49, abs=0.01)
    assert -e[2] / e[0] == pytest.approx(0.49, abs=0.01)


@pytest.mark.parametrize("nu", [0.2, 0.3, 0.45, 0.49])
def test_node_lattice_cube_carries_E_and_nu_exactly(nu):
    # the node lattice's cubes carry the same springs and the same volumetric energy, and under
    # uniform strain their corner forces are a trilinear element's: uniform strain is an exact
    # equilibrium of the cube under a pressure on its face (the face's tributary areas), so E
    # and nu come out to round-off of the direct solve, at any n (here 5 and 7), where the
    # paper's lattice is soft by about 0.5 / n
    for n in (5, 7):
        lat = cubic_box_lattice((n, n, n), 1e-3, boundary="cells")
        st = new_state(lat, ElasticMaterial(30e9, nu), 2450.0, EngineSettings())
        c = Conditions(lat)
        for a in range(3):
            c.roller(measure.face_pair(a)[0], a)
        c.pressure("x1", 1e6)
        h = im.quasi_static(st, c, [Increment()], im.ImplicitSettings(tol=1e-12),
                            measure_sets=["x0"], progress=False)
        e = measure.face_strains(lat, st.u)
        sig = measure.face_stress(lat, "x0", h.reaction["x0"][-1])[0]
        assert -sig / e[0] == pytest.approx(30e9, rel=1e-9)
        assert -e[1] / e[0] == pytest.approx(nu, abs=1e-9)
        assert -e[2] / e[0] == pytest.approx(nu, abs=1e-9)
