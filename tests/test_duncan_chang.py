"""Duncan-Chang model (Eqs. 2-5, 10), caps and flags, conversions, spring constants, driver."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from dlsm.material.driver import predict_curves
from dlsm.material.duncan_chang import (FLAG_NU_CAP, FLAG_SIGMA3_FLOOR, FLAG_STRESS_LEVEL_CAP, TABLE1,
                                        DCParams, DCSettings, dc_tangent, failure_q_kpa, hyperbola_eps_vol,
                                        hyperbola_q_kpa, pack, principal_material_kpa,
                                        principal_material_kpa_sym, tangent_moduli)
from dlsm.springs import particle_constants, spring_constants

ORIGINAL = DCSettings(modified=False)


def _by_hand(p: DCParams, s1: float, s3: float):
    """Eqs. 2-5 written out independently of the implementation."""
    sp = math.sin(math.radians(p.phi_deg))
    qf = (2 * p.c_kpa * math.cos(math.radians(p.phi_deg)) + 2 * s3 * sp) / (1 - sp)
    ei = p.K * p.pa_kpa * (s3 / p.pa_kpa) ** p.n
    q = s1 - s3
    et = ei * (1 - p.Rf * q / qf) ** 2
    omega = q / (ei * (1 - p.Rf * q / qf))
    nu = (p.G - p.F * math.log10(s3 / p.pa_kpa)) / (1 - p.D * omega) ** 2
    return et, nu, ei


@pytest.mark.parametrize("name", ["I", "II", "III"])
def test_tangent_matches_equations(name):
    p = TABLE1[name]
    pk = pack(p, ORIGINAL)
    for s3 in (300.0, 900.0, 2500.0):
        qf = failure_q_kpa(s3, pk)
        for lev in (0.0, 0.3, 0.7, 0.95):
            s1 = s3 + lev * qf
            et, nu, fl = dc_tangent(s1, s3, pk)
            et0, nu0, _ = _by_hand(p, s1, s3)
            assert et == pytest.approx(et0, rel=1e-12)  # same formula, rounding only
            cap = ORIGINAL.nu_cap
            if nu0 <= cap:
                assert nu == pytest.approx(nu0, rel=1e-12)
                assert fl == 0
            else:
                assert nu == cap and fl & FLAG_NU_CAP


def test_nu_cap_engages_for_rockfill_I_and_II_at_300kpa():
    # Table 1: G - F lg(300/pa) > 0.5 for rockfill I and II.
    s = DCSettings()
    for name in ("I", "II"):
        p = TABLE1[name]
        assert p.G - p.F * math.log10(300 / p.pa_kpa) > 0.5
        et, nu, fl = dc_tangent(300.0, 300.0, pack(p, s))
        # capped, then Eq. 10 blends in nu* with the weight w = 1/(1 + exp((1 - beta) gamma))
        # of an unloaded state (E_t = E_i): 6.5e-8
        w = 1.0 / (1.0 + math.exp((1.0 - s.beta) * s.gamma))
        assert nu == pytest.approx((1 - w) * s.nu_cap + w * s.nu_star, rel=1e-12) and fl & FLAG_NU_CAP
    _, nu, fl = dc_tangent(300.0, 300.0, pack(TABLE1["III"]))
    assert fl == 0 and 0 < nu < DCSettings().nu_cap


def test_modified_poisson_eq10():
    p = TABLE1["III"]
    s = DCSettings(modified=True, nu_cap=0.45)  # a cap above nu* so that Eq. 10 shows whole
    pk = pack(p, s)
    s3 = 900.0
    qf = failure_q_kpa(s3, pk)
    for lev in (0.0, 0.5, 0.8, 0.95):
        s1 = s3 + lev * qf
        et, nu, _ = dc_tangent(s1, s3, pk)
        et0, nu0, ei = _by_hand(p, s1, s3)
        w = 1.0 / (1.0 + math.exp((et0 / ei - s.beta) * s.gamma))
        assert nu == pytest.approx((1 - w) * nu0 + w * s.nu_star, rel=1e-12)
    # at q = 0 (alpha = 1) the weight is exp(-16.6) ~ 6e-8: the original ratio
    assert dc_tangent(s3, s3, pk)[1] == pytest.approx(dc_tangent(s3, s3, pack(p, ORIGINAL))[1], rel=1e-6)
    # near failure (alpha -> (1-0.99)^2 << beta) nu tends to nu*
    assert dc_tangent(s3 + qf / p.Rf, s3, pk)[1] == pytest.approx(s.nu_star, abs=0.05 * s.nu_star)


def test_caps_and_flags_keep_output_finite():
    p = TABLE1["I"]
    s = DCSettings()
    pk = pack(p, s)
    et, nu, fl = dc_tangent(50.0, -200.0, pk)  # tensile sigma3
    assert fl & FLAG_SIGMA3_FLOOR and np.isfinite(et) and et > 0
    s3 = 300.0
    qf = failure_q_kpa(s3, pk)
    et, nu, fl = dc_tangent(s3 + 3 * qf, s3, pk)  # beyond failure
    assert fl & FLAG_STRESS_LEVEL_CAP
    ei = p.K * p.pa_kpa * (s3 / p.pa_kpa) ** p.n
    assert et == pytest.approx(ei * (1 - s.stress_level_max) ** 2, rel=1e-12)
    rng = np.random.default_rng(3)
    s3v = rng.uniform(-1e4, 1e5, 2000)
    s1v = s3v + rng.uniform(0, 1e5, 2000)
    tm = tangent_moduli(s1v, s3v, p, s)
    assert np.all(np.isfinite(tm.E_t_kpa)) and np.all(tm.E_t_kpa > 0)
    assert np.all((tm.nu_t >= s.nu_min) & (tm.nu_t <= s.nu_cap))


def test_vectorised_equals_scalar_and_callable_from_njit():
    p = TABLE1["II"]
    s = DCSettings()
    pk = pack(p, s)
    s3 = np.array([[100.0, 300.0], [900.0, 2500.0]])
    s1 = s3 * 2.5
    tm = tangent_moduli(s1, s3, p, s)
    assert tm.E_t_kpa.shape == (2, 2)

    @numba.njit
    def inner(a, b, packed):
        e, nu, fl = dc_tangent(a, b, packed)
        return e, nu, fl

    for i in range(2):
        for j in range(2):
            assert (tm.E_t_kpa[i, j], tm.nu_t[i, j], tm.flags[i, j]) == inner(s1[i, j], s3[i, j], pk)


def test_params_dict_round_trip():
    p = TABLE1["I"]
    assert DCParams.from_dict(p.to_dict()) == p
    assert set(p.to_dict()) == {"c_kpa", "phi_deg", "K", "n", "Rf", "G", "F", "D", "pa_kpa"}
    with pytest.raises(KeyError):
        DCParams.from_dict({"c_kpa": 1.0})


def test_principal_material_kpa_signs_and_rotation():
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    d = np.diag([-1.0e6, -3.0e5, -5.0e5])  # Pa, tension positive: compressions 1000, 300, 500 kPa
    s = q @ d @ q.T
    s1, s3 = principal_material_kpa(s[None])
    assert s1[0] == pytest.approx(1000.0, rel=1e-12) and s3[0] == pytest.approx(300.0, rel=1e-12)
    a, b = principal_material_kpa_sym(s[0, 0], s[1, 1], s[2, 2], s[0, 1], s[1, 2], s[0, 2])
    assert a == pytest.approx(1000.0, rel=1e-9) and b == pytest.approx(300.0, rel=1e-9)  # trig. eigenvalues


def test_spring_constants_invert_to_nu():
    for nu in (0.0, 0.2, 0.25, 0.3, 0.42):
        kn, ks = spring_constants(30e9, nu, 6.0e3)
        assert kn == pytest.approx(3 * 30e9 / (6.0e3 * (1 - 2 * nu)))
        assert (kn - ks) / (4 * kn + ks) == pytest.approx(nu, abs=1e-12)  # energy matching, Eqs. 12, 20


@pytest.mark.parametrize("nu", [0.0, 0.1, 0.25, 0.3, 0.42, 0.49])
def test_particle_constants_carry_the_shear_and_bulk_moduli(nu):
    # The pair lattice of (k_n, k_s) has, by Eqs. 12 and 20, E_b = k_n alpha (1 - 2 nu_b) / 3 and
    # nu_b = (k_n - k_s) / (4 k_n + k_s); its shear modulus must be the particle's G and its bulk
    # modulus plus K_v the particle's K, to round-off; at nu <= 1/4 it is the paper's lattice.
    E, alpha = 30e9, 6.0e3
    kn, ks, kv = particle_constants(E, nu, alpha, True)
    nu_b = (kn - ks) / (4 * kn + ks)
    E_b = kn * alpha * (1 - 2 * nu_b) / 3
    assert ks >= 0.0 and kv >= 0.0 and nu_b <= 0.25 + 1e-15
    assert E_b / (2 * (1 + nu_b)) == pytest.approx(E / (2 * (1 + nu)), rel=1e-12)
    assert E_b / (3 * (1 - 2 * nu_b)) + kv == pytest.approx(E / (3 * (1 - 2 * nu)), rel=1e-12)
    if nu <= 0.25:
        assert (kn, ks, kv) == (*spring_constants(E, nu, alpha), 0.0)  # bit for bit
    assert particle_constants(E, nu, alpha, False) == (*spring_constants(E, nu, alpha), 0.0)


@pytest.mark.parametrize("name", ["I", "II", "III"])
@pytest.mark.parametrize("s3", [300.0, 900.0, 1500.0, 2500.0])
def test_driver_reproduces_hyperbola(name, s3):
    p = TABLE1[name]
    c = predict_curves(p, s3, settings=ORIGINAL)
    qf = failure_q_kpa(s3, pack(p))
    m = (c.eps_axial > 0) & (c.q_kpa <= qf)  # the hyperbola up to failure
    q_exact = hyperbola_q_kpa(c.eps_axial[m], s3, p)
    assert m.sum() > 100
    assert np.max(np.abs(c.q_kpa[m] / q_exact - 1)) < 1e-6  # the contract's accuracy of the reference
    f0 = p.G - p.F * math.log10(s3 / p.pa_kpa)
    if f0 < 0.42:  # no nu cap: volumetric strain follows the closed form as well
        ev = hyperbola_eps_vol(c.eps_axial[m], s3, p)
        assert np.max(np.abs(c.eps_vol[m] - ev)) < 1e-6 * np.max(c.eps_axial[m])


def test_driver_is_second_order():
    p = TABLE1["I"]
    errs = []
    for sub in (4, 8, 16):
        c = predict_curves(p, 900.0, eps_max=0.02, n_steps=50, substeps=sub, settings=ORIGINAL)
        errs.append(np.max(np.abs(c.q_kpa[1:] / hyperbola_q_kpa(c.eps_axial[1:], 900.0, p) - 1)))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((rates > 1.8) & (rates < 2.3))  # Heun: error ~ h^2


def test_modified_model_contracts_less_at_large_strain():
    # Eq. 10 pulls nu towards nu* = 0.42 as E_t/E_i -> 0: nu* > nu_t here, so less contraction than the original model
    p = TABLE1["III"]
    o = predict_curves(p, 300.0, settings=ORIGINAL)
    m = predict_curves(p, 300.0, settings=DCSettings(modified=True))
    assert np.allclose(o.q_kpa, m.q_kpa)  # E_t does not depend on nu
    assert m.eps_vol[-1] < o.eps_vol[-1]
    assert np.all(m.flags[1:] & FLAG_NU_CAP == 0)
