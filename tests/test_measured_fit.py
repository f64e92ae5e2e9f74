"""The fitter on real measured curves it was not tuned on (Karlsruhe fine sand, CC BY 4.0).

Data: Wichtmann & Triantafyllidis (2016), via the 4TU Sand Triaxial Test Database (Wang 2026);
see the header of tests/data/measured_karlsruhe_fine_sand.csv for source and conversions.
"""

from pathlib import Path

import numpy as np

from dlsm.material.calibration import fit_dc, model_q
from dlsm.material.triaxial_data import read_triaxial_csv

DATA = Path(__file__).parent / "data" / "measured_karlsruhe_fine_sand.csv"


def _q_misfit_to_peak(params, test, eps0):
    """RMS of (model - data) q up to the measured peak, over the peak q (independent of the
    fitter's own quality figure, so the test checks the curves, not the fitter's bookkeeping)."""
    ip = int(np.argmax(test.q_kpa))
    eps, q = test.eps_axial[: ip + 1], test.q_kpa[: ip + 1]
    qm = model_q(params, test.sigma3_kpa, eps, eps0)
    return float(np.sqrt(np.mean((qm - q) ** 2)) / q[ip])


def test_measured_sand_q_curves_followed_to_peak():
    tests = read_triaxial_csv(DATA)
    assert len({t.sigma3_kpa for t in tests}) == 5
    fit = fit_dc(tests, source=str(DATA))
    p = fit.params
    # physical sanity: a fine sand has c ~ 0 and phi in the 30-40 deg range; 0 < Rf < 1
    assert 0.0 <= p.c_kpa < 30.0 and 30.0 < p.phi_deg < 42.0 and 0.0 < p.Rf < 1.0
    misfit = [_q_misfit_to_peak(p, t, tf.eps0) for t, tf in zip(tests, fit.tests)]
    # The acceptance bar for measured curves: the hyperbola is a model, not the data, so a
    # few per cent misfit is the model's own error; 10 % on average and 15 % for the worst test.
    assert np.mean(misfit) <= 0.10, misfit
    assert max(misfit) <= 0.15, misfit
    # the fitter's reported quality agrees with the independent recomputation
    np.testing.assert_allclose([t.q_rms_rel for t in fit.tests], misfit, rtol=0.05, atol=1e-3)
