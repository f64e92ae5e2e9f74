"""Automatic parameter acquisition: round trips from Table 1 curves, robustness choices, refinement."""

from __future__ import annotations


import numpy as np
import pytest

from dlsm.material.calibration import fit_dc, fit_hyperbola
from dlsm.material.duncan_chang import (TABLE1, DCParams, failure_q_kpa, hyperbola_eps_vol, hyperbola_q_kpa,
                                        pack)
from dlsm.material.triaxial_data import TriaxialTest

SIGMA3S = (300.0, 900.0, 1500.0, 2500.0)
KEYS = ("c_kpa", "phi_deg", "K", "n", "Rf", "G", "F", "D")


def table1_tests(p: DCParams, sigma3s=SIGMA3S, npts: int = 40, noise: float = 0.0, seed: int = 0,
                 eps0: float = 0.0, softening: bool = False) -> list[TriaxialTest]:
    """Closed-form curves of the model from q = 0 to q = q_f exactly (the paper's truncation).
    noise: relative (per-reading) Gaussian noise on q and eps_vol; eps0: a seating offset (axial
    strain with q = 0 before loading starts); softening: a post-peak branch (q falls 20 %)."""
    rng = np.random.default_rng(seed)
    out = []
    for s3 in sigma3s:
        qf = failure_q_kpa(s3, pack(p))
        ei = p.K * p.pa_kpa * (s3 / p.pa_kpa) ** p.n
        ef = qf / (ei * (1 - p.Rf))
        e = np.linspace(0.0, ef, npts)
        q = hyperbola_q_kpa(e, s3, p)
        ev = hyperbola_eps_vol(e, s3, p)
        if softening:
            e2 = ef + np.linspace(0, 0.03, 11)[1:]
            e, q = np.concatenate([e, e2]), np.concatenate([q, qf * (1 - 0.2 * (e2 - ef) / 0.03)])
            ev = np.concatenate([ev, ev[-1] - 0.3 * (e2 - ef)])
        if noise:
            q = q * (1 + noise * rng.standard_normal(e.size))
            ev = ev * (1 + noise * rng.standard_normal(e.size))
        if eps0:
            pre = np.linspace(0.0, eps0, 4)[:-1]
            e = np.concatenate([pre, e + eps0])
            q = np.concatenate([0 * pre, q])
            ev = np.concatenate([pre, ev + eps0])
        out.append(TriaxialTest(f"T{s3:g}", float(s3), e, q, ev, np.arange(2, e.size + 2)))
    return out


def _rel(a: DCParams, b: DCParams) -> dict[str, float]:
    da, db = a.to_dict(), b.to_dict()
    return {k: abs(db[k] / da[k] - 1) for k in KEYS}


@pytest.mark.parametrize("name", ["I", "II", "III"])
@pytest.mark.parametrize("refine", [False, True])
def test_round_trip_exact_curves(name, refine):
    p = TABLE1[name]
    r = fit_dc(table1_tests(p), refine=refine)
    err = _rel(p, r.params)
    assert max(err.values()) < 5e-3, err  # the brief's 0.5 %; exact data give ~1e-9
    assert 0 < r.params.Rf < 1 and r.params.c_kpa >= 0
    for t in r.tests:
        assert t.q_rms_rel < 1e-6 and t.ev_rms < 1e-8  # exact curves: rounding-level misfit


@pytest.mark.parametrize("name", ["I", "II", "III"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_with_one_percent_noise(name, seed):
    p = TABLE1[name]
    r = fit_dc(table1_tests(p, noise=0.01, seed=seed))
    err = _rel(p, r.params)
    for k in ("c_kpa", "phi_deg", "K", "Rf"):
        assert err[k] < 0.05, (k, err)
    # n is small (0.16-0.18) and comes from a straight line through four E_i values whose lg(sigma3/pa)
    # spans only 0.47-1.39: with 1 % noise its spread over 30 fits was +-0.02 (up to 13 % of n), so it
    # is checked in absolute terms at the statistical spread, not at 5 %.
    assert abs(r.params.n - p.n) < 0.025
    assert r.cost_q[1] <= r.cost_q[0] and r.cost_v[1] <= r.cost_v[0]  # refinement never ends worse
    for t in r.tests:
        assert t.q_rms_rel < 0.02  # 1 % noise per reading: RMS misfit of that order, not more


def test_refinement_never_worse_and_helps_on_model_error():
    # curves of two materials mixed (I at low, III at high pressure): no DC parameter set fits them,
    # the closed-form estimate is far from optimal and the refinement must improve or keep it.
    tests = table1_tests(TABLE1["I"], sigma3s=(300.0, 900.0)) + table1_tests(TABLE1["III"], sigma3s=(1500.0, 2500.0))
    r0 = fit_dc(tests, refine=False)
    r1 = fit_dc(tests, refine=True)
    assert r1.cost_q[1] <= r0.cost_q[1] and r1.cost_v[1] <= r0.cost_v[1]
    assert r1.cost_q[1] < 0.9 * r0.cost_q[1]
    assert sum(t.q_rms_rel**2 for t in r1.tests) == pytest.approx(r1.cost_q[1], rel=1e-9)


def test_post_peak_branch_is_ignored():
    p = TABLE1["II"]
    r = fit_dc(table1_tests(p, softening=True))
    assert max(_rel(p, r.params).values()) < 5e-3  # only points up to the peak enter
    assert all(t.n_used == 40 for t in r.tests)


def test_seating_offset_is_found():
    p = TABLE1["I"]
    r = fit_dc(table1_tests(p, eps0=0.002))
    assert all(t.eps0 == pytest.approx(0.002, rel=1e-3) for t in r.tests)
    err = _rel(p, r.params)
    assert max(err[k] for k in ("c_kpa", "phi_deg", "K", "n", "Rf", "G", "F")) < 5e-3
    # without the offset the initial modulus is badly underestimated
    r0 = fit_dc(table1_tests(p, eps0=0.002), fit_offset=False)
    assert _rel(p, r0.params)["K"] > 0.1


def test_cohesionless_sand_keeps_c_non_negative():
    sand = DCParams(0.0, 36.0, 600.0, 0.5, 0.85, 0.35, 0.1, 2.0)
    for seed in range(4):
        r = fit_dc(table1_tests(sand, noise=0.01, seed=seed))
        assert r.params.c_kpa >= 0.0
        assert r.params.phi_deg == pytest.approx(36.0, abs=1.0)
        assert 0 < r.params.Rf < 1


def test_rf_is_qf_over_qult_not_misprint():
    # Eq. 8 as printed (mean q*/b) would give ~1e7 here; the corrected Eq. 8 (docs/model.md): R_f = mean(q* b) ~ 0.9
    r = fit_dc(table1_tests(TABLE1["I"]))
    assert r.params.Rf == pytest.approx(0.9135, rel=1e-6)
    for t in r.tests:
        assert t.q_peak_kpa * t.b == pytest.approx(0.9135, rel=1e-6)


def test_hyperbola_fit_exact():
    e = np.linspace(0, 0.05, 30)
    q = e / (2e-6 + 3e-4 * e)
    a, b, e0 = fit_hyperbola(e, q, fit_offset=True)
    assert a == pytest.approx(2e-6, rel=1e-6) and b == pytest.approx(3e-4, rel=1e-6) and abs(e0) < 1e-9


def test_refinement_at_the_edge_of_the_parameter_range_keeps_the_estimate():
    """A material just inside the top of DCParams' K range (1e6): the refinement's trial points
    step past it (the Jacobian's forward difference in ln K, ~1.5e-8, beyond the 1e-9 margin;
    the closed-form estimate itself stays inside, its rounding ~1e-12), and a trial out of range
    is the optimiser's business, not bad input: the fit returns the data's parameters."""
    import dataclasses

    p = dataclasses.replace(TABLE1["II"], K=1.0e6 * (1.0 - 1e-9))
    r = fit_dc(table1_tests(p), refine=True)
    assert r.params.K == pytest.approx(p.K, rel=5e-3)  # exact data: the round trip's 0.5 %
