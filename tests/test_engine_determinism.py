"""Same input, same result, bit for bit, with 1 and 2 numba threads."""

import numba
import numpy as np
import pytest

from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1, DCSettings
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.solvers.run import Increment


def run(threads: int, material):
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        lat = cubic_box_lattice((7, 6, 5), 1.0e-3)
        st = new_state(lat, material, 2000.0, EngineSettings(fracture=True, un_star_m=2e-6,
                                                     parallel_min_particles=0))
        c = Conditions(lat)
        c.fix("x0")
        c.pressure("y1", 1.0, name="p")
        c.displacement_control("pull", "x1", 0)
        incs = [Increment(factors={"p": 100e3}), Increment(displacements_m={"pull": 3e-6}),
                Increment(displacements_m={"pull": 6e-6})]
        ex.quasi_static(st, c, incs, ex.QuasiStaticSettings(tol=1e-4, max_steps=400),
                        measure_sets=["x0"], progress=False)
        return st
    finally:
        numba.set_num_threads(before)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
@pytest.mark.parametrize("material", [ElasticMaterial(1e8, 0.3),
                                      DCMaterial(TABLE1["II"], DCSettings(nu_cap=0.35, nu_star=0.35))],
                         ids=["elastic", "duncan-chang"])
def test_bitwise_identical_with_one_and_two_threads(material):
    a = run(1, material)
    b = run(2, material)
    assert a.steps == b.steps
    assert a.n_broken() == b.n_broken() > 0  # fracture took part
    for name in ("u", "v", "force", "stress", "strain", "E_t", "nu_t", "kn_p", "bforce", "bond_state"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
