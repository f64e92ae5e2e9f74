"""A start offset of q: a seating load (q > 0 at the first reading: the specimen was already on its
curve when the strains were zeroed), taken up by the fit's start offset, and a load cell not
zeroed (every q shifted by a constant), removed by ``q_zero="first"`` / ``dlsm fit --q-zero first``."""

from __future__ import annotations

import numpy as np
import pytest

from dlsm.material.calibration import fit_dc
from dlsm.material.duncan_chang import TABLE1, failure_q_kpa, hyperbola_eps_vol, hyperbola_q_kpa, pack
from dlsm.material.triaxial_data import TriaxialTest, read_triaxial_csv, write_triaxial_csv

P = TABLE1["I"]
SIGMA3S = (300.0, 900.0, 1500.0, 2500.0)
Q_KEYS = ("c_kpa", "phi_deg", "K", "n", "Rf")
V_KEYS = ("G", "F")
QF_LOW = failure_q_kpa(SIGMA3S[0], pack(P))


def _rel(a, b, keys):
    return {k: abs(getattr(a, k) - getattr(b, k)) / abs(getattr(b, k)) for k in keys}


def model_tests(q0: float = 0.0, npts: int = 40) -> tuple[list[TriaxialTest], list[float]]:
    """The model's drained curves up to q = q_f, with strains zeroed where q = q0 (a seating
    load: the readings start at q0, eps_axial = eps_vol = 0); returns the tests and the seating
    strains (the hyperbola's strain at q0)."""
    tests, seat = [], []
    for s3 in SIGMA3S:
        qf = failure_q_kpa(s3, pack(P))
        ei = P.K * P.pa_kpa * (s3 / P.pa_kpa) ** P.n
        ef = qf / (ei * (1 - P.Rf))  # strain at q = q_f (Eq. 5)
        es = q0 / (ei * (1 - P.Rf * q0 / qf))
        e = np.linspace(0.0, ef - es, npts)
        q = hyperbola_q_kpa(e + es, s3, P)
        ev = hyperbola_eps_vol(e + es, s3, P) - hyperbola_eps_vol(np.array([es]), s3, P)[0]
        tests.append(TriaxialTest(f"T{s3:g}", s3, e, q, ev, np.arange(2, npts + 2)))
        seat.append(es)
    return tests, seat


@pytest.mark.parametrize("frac", [0.01, 0.05])
def test_seating_load_is_taken_up_by_the_start_offset(frac):
    tests, seat = model_tests(q0=frac * QF_LOW)
    assert all(t.q_kpa[0] == pytest.approx(frac * QF_LOW) for t in tests)
    fit = fit_dc(tests)
    # The readings are the model's own curves and the offset is a parameter of the fit: every
    # parameter comes back to the least-squares precision (ftol 1e-12 on the cost: ~sqrt(1e-12)
    # = 1e-6 relative); D enters nu_t only as D eps1 (~1e-3 of it here) and is 1e3 times looser.
    for k, r in _rel(fit.params, P, Q_KEYS + V_KEYS).items():
        assert r < 1e-6, (k, r)
    assert _rel(fit.params, P, ("D",))["D"] < 1e-3
    for t, es in zip(fit.tests, seat):  # the fitted offset is the seating strain, negative
        assert t.eps0 == pytest.approx(-es, rel=1e-6)
    # without the offset the seating load stiffens E_i at low and high pressure unequally
    r0 = _rel(fit_dc(tests, fit_offset=False).params, P, ("K", "n"))
    assert max(r0.values()) > 0.01, r0


def test_load_cell_offset_is_removed_by_q_zero_first(tmp_path):
    tests, _ = model_tests()
    dq = 0.02 * QF_LOW  # a load cell left at 2 % of the lowest strength
    shifted = [TriaxialTest(t.test_id, t.sigma3_kpa, t.eps_axial, t.q_kpa + dq, t.eps_vol) for t in tests]
    clean_f, shifted_f = tmp_path / "clean.csv", tmp_path / "shifted.csv"
    write_triaxial_csv(clean_f, tests)
    write_triaxial_csv(shifted_f, shifted)
    clean = fit_dc(read_triaxial_csv(clean_f)).params
    zeroed = read_triaxial_csv(shifted_f, q_zero="first")
    assert all(t.q_kpa[0] == 0.0 for t in zeroed)
    # The files hold 7 significant digits: q differs from the clean file's by rounding (1e-6 of
    # q_f), and the fit's parameters move by the same order; 1e-4 leaves a factor 100.
    for k, r in _rel(fit_dc(zeroed).params, clean, Q_KEYS + V_KEYS + ("D",)).items():
        assert r < 1e-4, (k, r)
    # kept as measured, a constant shift is not a seating load: the start offset cannot undo it
    kept = _rel(fit_dc(read_triaxial_csv(shifted_f)).params, clean, ("K", "n"))
    assert max(kept.values()) > 0.01, kept
