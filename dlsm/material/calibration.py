"""Automatic acquisition of the Duncan-Chang parameters from drained triaxial curves (paper section 2.1,
with the Eq. 8 misprint corrected, docs/model.md), plus an optional least-squares refinement.

Choices (real curves have a start offset, a peak with softening, dilation, scattered E_i):

* **Points used.** Every fit uses the points of a test up to and including its peak (the largest q);
  the DC model is a pre-failure model, softening after the peak is not its business.
* **Start offset.** The hyperbola is fitted as ``q = x/(a + b x)``, ``x = max(eps1 - eps0, 0)``, with a
  per-test offset ``eps0`` (bedding/seating of the platens), bounded to
  ``[-0.1, 0.25] * eps1_peak``, kept only when it lowers the residual sum of squares of q by more
  than the fraction 10/N (N points; an F-test at p ~ 0.002: one extra parameter fitted to noise
  lowers it by about 1/N), because a free offset trades against the initial slope and costs
  accuracy in E_i (hence K, n) on curves that start at the origin; ``fit_offset=False`` fixes ``eps0 = 0``.
  ``eps0 > 0`` (bedding: q = 0 while the platens close) is taken as a purely axial strain: the
  model curves of a test are ``q(eps1 - eps0)`` and ``eps0 + eps_vol(eps1 - eps0)``. ``eps0 < 0``
  (a seating load: q > 0 at the first reading, the specimen already on its curve when the
  strains were zeroed) gives ``q(eps1 - eps0)`` and ``eps_vol(eps1 - eps0) - eps_vol(-eps0)``,
  both strains counted from the zero reading; the closed-form Poisson line adds the seating's
  lateral strain, computed from its own f_j, D_j (a few fixed-point passes). For curves that
  start at the origin the fitted offset is ~0.
* **Hyperbola** (Eq. 1): non-linear least squares of q (scipy ``least_squares``), started from the
  linearised fit ``eps/q = a + b eps``. ``E_i = 1/a`` (Eq. 6).
* **K, n** (Eq. 7): straight line of ``lg(E_i/p_a)`` against ``lg(sigma3/p_a)``.
* **Peak strength** ``q*_j``: the fitted hyperbola at the peak's strain, not the single largest
  reading, so that measurement noise is averaged rather than its largest excursion taken.
* **R_f** (Eq. 8 corrected): ``R_f = mean(q*_j b_j)`` (= q_f/q_ult), clipped to [0.05, 0.999].
* **c, phi** (Eq. 9): ``sigma1* = A sigma3 + B``; ``sin(phi) = (A-1)/(A+1)``, ``c = B/(2 sqrt(A))``.
  A negative intercept gives ``c = 0`` with the line forced through the origin; ``A <= 1`` gives
  ``phi = 0`` and ``c = mean(q*)/2``. Both are recorded in ``notes``.
* **Poisson part** (Duncan et al. 1980): lateral strain ``eps3 = (eps_vol - eps1)/2``; per test the
  line ``(-eps3)/eps1 = f_j + D_j (-eps3)`` over the points up to peak with ``q >= 0.2 q_peak`` (below
  that the ratio is dominated by seating and by dividing noise by a small strain);
  ``f_j = G - F lg(sigma3/p_a)`` by a straight line; ``D = mean(D_j)``.
* **Refinement** (``refine=True``): least squares of the model's closed-form curves against all tests
  at once, in two decoupled parts (at constant sigma3 the q curve depends on K, n, R_f and the offsets,
  the eps_vol curve on G, F, D only): (K, n, R_f, eps0_j) on q with c, phi kept from the peak
  strengths (q up to peak cannot separate c, phi from R_f), then (G, F, D) on eps_vol. Each part keeps
  its closed-form estimate unless the refined cost is lower: it never ends worse.

Fit quality per test: ``q_rms_rel`` = RMS of (q_model - q) over the points up to peak, divided by the
test's peak q; ``ev_rms`` = RMS of (eps_vol_model - eps_vol) (fraction) over the same points. The
model here is the fitted DC model itself (closed form, no caps); :func:`cap_report` says where the
simulation caps of :class:`DCSettings` will engage (e.g. nu_t > nu_cap at low sigma3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from dlsm.errors import InputError
from dlsm.material.duncan_chang import PA_KPA, DCParams, DCSettings
from dlsm.material.triaxial_data import TriaxialTest

RF_MIN, RF_MAX = 0.05, 0.999
OFFSET_BOUNDS = (-0.1, 0.25)  # eps0 / eps1_peak
OFFSET_F_TEST = 10.0  # an offset must cut the q residual sum of squares by more than this/N (F-test, p ~ 0.002)
PEAK_WEIGHT = 1.0  # weight of the peak-strength residuals against one whole curve in the q refinement
POISSON_MIN_LEVEL = 0.2  # q/q_peak below which points do not enter the Poisson line
POISSON_SEATING_ITER = 8  # passes of the seated Poisson line; each scales the error by ~|eps0|/eps1 (offset bound: <= 0.1)


@dataclass
class TestFit:
    """Per-test results (kPa, strain fractions)."""

    test_id: str
    sigma3_kpa: float
    n_used: int  # points up to and including the peak
    a: float  # hyperbola, 1/kPa
    b: float  # 1/kPa
    eps0: float  # start offset (fraction)
    E_i_kpa: float
    q_peak_kpa: float  # q*_j
    f: float  # Poisson intercept f_j
    D_j: float
    q_rms_rel: float = math.nan
    ev_rms: float = math.nan


@dataclass
class FitResult:
    params: DCParams
    closed_form: DCParams
    tests: list[TestFit]
    cost_q: tuple[float, float]  # (closed form, final): sum over tests of q_rms_rel**2
    cost_v: tuple[float, float]  # (closed form, final): sum over tests of ev_rms**2
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        """The ``dlsm fit --json`` object: the parameters plus ``tests``."""
        d: dict = self.params.to_dict()
        d["tests"] = [
            {"test_id": t.test_id, "sigma3_kpa": t.sigma3_kpa, "q_rms_rel": t.q_rms_rel,
             "ev_rms": t.ev_rms, "eps0": t.eps0, "n_used": t.n_used}
            for t in self.tests
        ]
        d["notes"] = list(self.notes)
        return d


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares straight line y = s x + i; returns (slope, intercept)."""
    s, i = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return float(s), float(i)


def _q_hyp(eps: np.ndarray, a: float, b: float, eps0: float) -> np.ndarray:
    x = np.maximum(eps - eps0, 0.0)
    return x / (a + b * x)


def _ev_model(eps: np.ndarray, f: float, D: float, eps0: float) -> np.ndarray:
    x = np.maximum(eps - eps0, 0.0)
    den = np.maximum(1.0 - D * x, 1e-9)
    ev = eps - 2.0 * f * x / den  # eps_vol = eps1 + 2 eps3, lateral strain from the elastic part x only
    if eps0 < 0.0:  # seated before the strain zero: the data's eps_vol is zero there too
        ev = ev + 2.0 * f * (-eps0) / max(1.0 + D * eps0, 1e-9)
    return ev


def peak_index(q: np.ndarray) -> int:
    return int(np.argmax(q))


def fit_hyperbola(eps: np.ndarray, q: np.ndarray, fit_offset: bool = True) -> tuple[float, float, float]:
    """Fit q = x/(a + b x), x = max(eps - eps0, 0) to points (up to peak). Returns (a, b, eps0).

    eps fraction, q kPa; a in 1/kPa (1/E_i), b in 1/kPa (1/q_ult).
    """
    eps = np.asarray(eps, float)
    q = np.asarray(q, float)
    qp = float(np.max(q))
    ep = float(eps[np.argmax(q)])
    m = (q > 0.05 * qp) & (eps > 0)
    if m.sum() >= 2:
        b0, a0 = _line(eps[m], eps[m] / q[m])
    else:
        a0, b0 = ep / max(qp, 1e-12) * 0.5, 1.0 / max(qp, 1e-12)
    if not a0 > 0:
        a0 = 0.2 * ep / qp
    b0 = max(b0, 1e-3 / qp)
    scale_a, scale_b = a0, 1.0 / qp
    lo, hi = (OFFSET_BOUNDS[0] * ep, OFFSET_BOUNDS[1] * ep) if fit_offset else (0.0, 0.0)

    def res(th):
        a = scale_a * math.exp(th[0])
        b = scale_b * th[1]
        e0 = th[2] if fit_offset else 0.0
        return (_q_hyp(eps, a, b, e0) - q) / qp

    th0 = np.array([0.0, b0 / scale_b, 0.0])
    if fit_offset:
        r = least_squares(res, th0, bounds=([-20, 0.0, lo], [20, np.inf, hi + 1e-300]),
                          x_scale=[1.0, 1.0, max(ep, 1e-6) * 0.05], xtol=1e-14, ftol=1e-14, gtol=1e-14)
        th = r.x
    else:
        r = least_squares(lambda t: res(np.array([t[0], t[1], 0.0])), th0[:2],
                          bounds=([-20, 0.0], [20, np.inf]), xtol=1e-14, ftol=1e-14, gtol=1e-14)
        th = np.array([r.x[0], r.x[1], 0.0])
    return scale_a * math.exp(th[0]), scale_b * th[1], float(th[2])


def _qf(c: float, phi_deg: float, s3: np.ndarray) -> np.ndarray:
    s = math.sin(math.radians(phi_deg))
    return (2 * c * math.cos(math.radians(phi_deg)) + 2 * s3 * s) / (1 - s)


def model_q(params: DCParams, sigma3_kpa: float, eps: np.ndarray, eps0: float = 0.0) -> np.ndarray:
    """Closed-form q (kPa) of the fitted model at constant sigma3, with start offset eps0."""
    ei = params.K * params.pa_kpa * (sigma3_kpa / params.pa_kpa) ** params.n
    b = params.Rf / float(_qf(params.c_kpa, params.phi_deg, np.array(sigma3_kpa)))
    return _q_hyp(np.asarray(eps, float), 1.0 / ei, b, eps0)


def model_eps_vol(params: DCParams, sigma3_kpa: float, eps: np.ndarray, eps0: float = 0.0) -> np.ndarray:
    """Closed-form eps_vol (fraction, > 0 contraction) of the fitted original model, no caps."""
    f = params.G - params.F * math.log10(sigma3_kpa / params.pa_kpa)
    return _ev_model(np.asarray(eps, float), f, params.D, eps0)


def _quality(params: DCParams, t: TriaxialTest, n_used: int, eps0: float, q_peak: float) -> tuple[float, float]:
    e = t.eps_axial[:n_used]
    rq = (model_q(params, t.sigma3_kpa, e, eps0) - t.q_kpa[:n_used]) / q_peak
    rv = model_eps_vol(params, t.sigma3_kpa, e, eps0) - t.eps_vol[:n_used]
    return float(np.sqrt(np.mean(rq**2))), float(np.sqrt(np.mean(rv**2)))


def fit_dc(
    tests: list[TriaxialTest],
    pa_kpa: float = PA_KPA,
    refine: bool = True,
    fit_offset: bool = True,
    source: str = "data",
) -> FitResult:
    """Duncan-Chang parameters from >= 3 drained triaxial tests (see the module docstring).

    tests: kPa, strain fractions, compression positive. source: name used in error messages.
    """
    if len({round(t.sigma3_kpa, 6) for t in tests}) < 3:
        raise InputError("the fit needs tests at three or more confining pressures", path=source)
    notes: list[str] = []
    per: list[TestFit] = []
    for t in tests:
        ip = peak_index(t.q_kpa)
        n_used = ip + 1
        if n_used < 4 or t.q_kpa[ip] <= 0:
            raise InputError(f"test {t.test_id!r}: only {n_used} point(s) up to its peak q "
                             f"({t.q_kpa[ip]:g} kPa); at least 4 are needed", path=source,
                             line=int(t.lines[0]) if t.lines.size else None)
        e, q = t.eps_axial[:n_used], t.q_kpa[:n_used]
        a, b, e0 = fit_hyperbola(e, q, False)
        if fit_offset:  # keep an offset only where the data ask for it (see module docstring)
            a1, b1, e1 = fit_hyperbola(e, q, True)
            ssr0 = float(np.sum((_q_hyp(e, a, b, 0.0) - q) ** 2))
            ssr1 = float(np.sum((_q_hyp(e, a1, b1, e1) - q) ** 2))
            if ssr1 < ssr0 * (1.0 - OFFSET_F_TEST / n_used):
                a, b, e0 = a1, b1, e1
        q_peak = float(_q_hyp(np.array([e[-1]]), a, b, e0)[0])
        # Poisson line
        x1 = e - e0
        ev = t.eps_vol[:n_used] - e0
        m = (q >= POISSON_MIN_LEVEL * q[-1]) & (x1 > 0)
        if m.sum() < 2:
            m = x1 > 0
        lat = 0.5 * (x1[m] - ev[m])  # -eps3
        Dj, fj = _line(lat, lat / x1[m]) if m.sum() >= 2 else (0.0, float(np.mean(lat / x1[m])))
        if e0 < 0.0 and m.sum() >= 2:  # seated: add the seating's lateral strain, which the data do not see
            lat0 = lat
            for _ in range(POISSON_SEATING_ITER):  # a fixed point: the seating strain depends on f_j, D_j
                lat = lat0 + fj * (-e0) / max(1.0 + Dj * e0, 1e-9)
                Dj, fj = _line(lat, lat / x1[m])
        per.append(TestFit(t.test_id, t.sigma3_kpa, n_used, a, b, e0, 1.0 / a, q_peak, fj, Dj))

    s3 = np.array([p.sigma3_kpa for p in per])
    ls3 = np.log10(s3 / pa_kpa)
    n_exp, lgK = _line(ls3, np.log10(np.array([p.E_i_kpa for p in per]) / pa_kpa))  # Eq. 7
    K = 10.0**lgK
    if n_exp < 0:
        notes.append(f"E_i decreases with sigma3 (n = {n_exp:.3g} < 0)")
    qs = np.array([p.q_peak_kpa for p in per])
    rf_raw = float(np.mean(qs * np.array([p.b for p in per])))  # Eq. 8 corrected
    Rf = min(max(rf_raw, RF_MIN), RF_MAX)
    if Rf != rf_raw:
        notes.append(f"R_f = mean(q*_j b_j) = {rf_raw:.4g} clipped to {Rf:.4g}")
    s1 = qs + s3  # Eq. 9
    A, B = _line(s3, s1)
    if A <= 1.0:
        notes.append("peak strength does not rise with sigma3: phi = 0, c = mean(q*)/2")
        phi, c = 0.0, float(np.mean(qs)) / 2.0
    elif B < 0.0:
        A = float(np.sum(s1 * s3) / np.sum(s3 * s3))
        notes.append("negative intercept of sigma1* vs sigma3: c = 0, line through the origin")
        phi = math.degrees(math.asin((A - 1) / (A + 1))) if A > 1 else 0.0
        c = 0.0
    else:
        phi = math.degrees(math.asin((A - 1) / (A + 1)))
        c = B / (2.0 * math.sqrt(A))
    F_neg, G = _line(ls3, np.array([p.f for p in per]))
    F = -F_neg
    D = float(np.mean([p.D_j for p in per]))
    closed = DCParams(c, phi, K, n_exp, Rf, G, F, D, pa_kpa)

    def cost_q_of(params: DCParams, offsets: list[float]) -> float:
        return sum(_quality(params, t, p.n_used, e0, p.q_peak_kpa)[0] ** 2 for t, p, e0 in zip(tests, per, offsets))

    def cost_v_of(params: DCParams, offsets: list[float]) -> float:
        return sum(_quality(params, t, p.n_used, e0, p.q_peak_kpa)[1] ** 2 for t, p, e0 in zip(tests, per, offsets))

    offsets = [p.eps0 for p in per]
    cq0 = cost_q_of(closed, offsets)
    cv0 = cost_v_of(closed, offsets)
    final, cq1, cv1 = closed, cq0, cv0
    if refine:
        final, offsets, cq1 = _refine_q(tests, per, closed, offsets, cq0, fit_offset)
        final, cv1 = _refine_v(tests, per, final, offsets, cost_v_of(final, offsets))
        if cq1 < cq0 * (1 - 1e-12) or cv1 < cv0 * (1 - 1e-12):
            notes.append(f"refined: q cost {cq0:.3g} -> {cq1:.3g}, eps_vol cost {cv0:.3g} -> {cv1:.3g}")
    for t, p, e0 in zip(tests, per, offsets):
        p.eps0 = e0
        p.q_rms_rel, p.ev_rms = _quality(final, t, p.n_used, e0, p.q_peak_kpa)
    return FitResult(final, closed, per, (cq0, cq1), (cv0, cv1), notes)


def _refine_q(tests, per, start: DCParams, offsets, cost0, fit_offset):
    m = len(tests)
    eps_p = np.array([t.eps_axial[p.n_used - 1] for t, p in zip(tests, per)])
    free = [j for j in range(m) if fit_offset and offsets[j] != 0.0]  # offsets the per-test fits kept

    def unpack(th):
        p = DCParams(start.c_kpa * th[3], start.phi_deg * th[4], start.K * math.exp(th[0]), th[1], th[2],
                     start.G, start.F, start.D, start.pa_kpa)
        offs = [0.0] * m
        for k, j in enumerate(free):
            offs[j] = float(th[5 + k])
        return p, offs

    def res(th):
        p, offs = unpack(th)
        out = []
        for t, tf, e0 in zip(tests, per, offs):
            e = t.eps_axial[: tf.n_used]
            out.append((model_q(p, t.sigma3_kpa, e, e0) - t.q_kpa[: tf.n_used]) / tf.q_peak_kpa / math.sqrt(tf.n_used))
        qf = _qf(p.c_kpa, p.phi_deg, s3)
        out.append(PEAK_WEIGHT * (qf - q_star) / q_star)
        return np.concatenate(out)

    s3 = np.array([t.sigma3_kpa for t in tests])
    q_star = np.array([tf.q_peak_kpa for tf in per])
    c_hi = 1e3 if start.c_kpa > 0 else 1.0
    th0 = [0.0, start.n, start.Rf, 1.0, 1.0] + [offsets[j] for j in free]
    lo = [-5.0, -2.0, RF_MIN, 0.0, 0.0] + [OFFSET_BOUNDS[0] * eps_p[j] for j in free]
    hi = [5.0, 3.0, RF_MAX, c_hi, 89.0 / max(start.phi_deg, 1e-3)] + [OFFSET_BOUNDS[1] * eps_p[j] for j in free]
    th0 = np.clip(th0, lo, hi)
    try:
        r = least_squares(res, th0, bounds=(lo, hi), x_scale="jac", xtol=1e-12, ftol=1e-12)
    except (ValueError, FloatingPointError, InputError):  # InputError: a trial left DCParams' range
        return start, offsets, cost0
    p, offs = unpack(r.x)
    c1 = float(np.sum(res(r.x)[: -len(tests)] ** 2))  # the curves' misfit alone decides
    if c1 < cost0:
        return p, offs, c1
    return start, offsets, cost0


def _refine_v(tests, per, start: DCParams, offsets, cost0):
    emax = max(float(t.eps_axial[p.n_used - 1] - e0) for t, p, e0 in zip(tests, per, offsets))

    def unpack(th):
        return DCParams(start.c_kpa, start.phi_deg, start.K, start.n, start.Rf, th[0], th[1], th[2], start.pa_kpa)

    def res(th):
        p = unpack(th)
        out = []
        for t, tf, e0 in zip(tests, per, offsets):
            e = t.eps_axial[: tf.n_used]
            out.append((model_eps_vol(p, t.sigma3_kpa, e, e0) - t.eps_vol[: tf.n_used]) / math.sqrt(tf.n_used))
        return np.concatenate(out)

    dmax = 0.95 / max(emax, 1e-9)
    th0 = np.array([start.G, start.F, min(start.D, 0.9 * dmax)])
    try:
        r = least_squares(res, th0, bounds=([-np.inf, -np.inf, -np.inf], [np.inf, np.inf, dmax]),
                          x_scale="jac", xtol=1e-12, ftol=1e-12)
    except (ValueError, FloatingPointError, InputError):  # InputError: a trial left DCParams' range
        return start, cost0
    c1 = float(np.sum(res(r.x) ** 2))
    if c1 < cost0:
        return unpack(r.x), c1
    return start, cost0


def cap_report(params: DCParams, sigma3_kpa: float, settings: DCSettings = DCSettings()) -> dict:
    """Where the simulation caps engage at this confinement: the initial nu_t = G - F lg(sigma3/p_a)
    against ``settings.nu_cap`` and the sigma3 floor. Returns {"nu0": float, "nu_cap_hit": bool,
    "sigma3_floor_hit": bool}."""
    s3 = max(sigma3_kpa, settings.sigma3_floor_kpa)
    nu0 = params.G - params.F * math.log10(s3 / params.pa_kpa)
    return {"nu0": nu0, "nu_cap_hit": bool(nu0 > settings.nu_cap),
            "sigma3_floor_hit": bool(sigma3_kpa < settings.sigma3_floor_kpa)}
