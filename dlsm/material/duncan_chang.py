"""The Duncan-Chang (E-nu) hyperbolic model, paper Eqs. 1-10, and the DLSM spring constants (Eqs. 12, 20).

Conventions (material level): stresses in kPa, compression positive; strains as fractions,
compression positive; ``sigma1 >= sigma3`` are the largest and smallest principal compressions.
The one place where solver signs/units (tension positive, Pa) switch to these is
:func:`principal_material_kpa`.

Model (docs/model.md, Eqs. 1-10):

* ``q = sigma1 - sigma3``; ``q_f = (2 c cos(phi) + 2 sigma3 sin(phi)) / (1 - sin(phi))`` (Mohr-Coulomb);
* ``E_i = K p_a (sigma3/p_a)**n`` (Eq. 3); ``E_t = E_i (1 - R_f q/q_f)**2`` (Eq. 2);
* ``eps1 = q / (E_i (1 - R_f q/q_f))`` (Eq. 5, the hyperbola's axial strain at q);
* ``nu_t = (G - F lg(sigma3/p_a)) / (1 - D eps1)**2`` (Eq. 4);
* modified model (Eq. 10): ``alpha = E_t/E_i``, ``w = 1/(1 + exp((alpha - beta) gamma))``,
  ``nu' = (1 - w) nu_t + w nu*``.

Caps (all in :class:`DCSettings`, each reported by a bit in the returned ``flags``):

* ``sigma3`` below ``sigma3_floor_kpa`` (including tension) is raised to it for ``E_i``, ``q_f``
  and ``nu_t`` -> ``FLAG_SIGMA3_FLOOR``;
* the stress level ``S = R_f q / q_f`` is capped at ``stress_level_max`` (< 1) so that
  ``E_t >= E_i (1 - stress_level_max)**2 > 0`` -> ``FLAG_STRESS_LEVEL_CAP``;
* ``nu`` is kept in ``[nu_min, nu_cap]`` (``nu_cap < 0.5``: at 0.5 the lattice's k_n of Eq. 12
  diverges; Table 1's rockfill I and II give ``nu_t > 0.5`` at 300 kPa) -> ``FLAG_NU_CAP``
  (upper) / ``FLAG_NU_FLOOR`` (lower). ``1 - D eps1 <= 0`` counts as ``nu_t`` above the cap.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike

PA_KPA = 101.4  # atmospheric pressure used by the paper, kPa

FLAG_SIGMA3_FLOOR = 1
FLAG_STRESS_LEVEL_CAP = 2
FLAG_NU_CAP = 4
FLAG_NU_FLOOR = 8

PARAM_KEYS = ("c_kpa", "phi_deg", "K", "n", "Rf", "G", "F", "D", "pa_kpa")


@dataclass(frozen=True)
class DCParams:
    """The eight Duncan-Chang parameters (c in kPa, phi in degrees, the rest dimensionless)."""

    c_kpa: float
    phi_deg: float
    K: float
    n: float
    Rf: float
    G: float
    F: float
    D: float
    pa_kpa: float = PA_KPA

    def __post_init__(self) -> None:
        """Refuse values outside the model's physical range (:class:`dlsm.errors.InputError`, one
        line): what contradicts a definition, and magnitudes no soil has that make the model's
        arithmetic overflow. n < 0, D < 0 and any finite G, F are kept: fits of real curves give
        them (E_i falling with sigma3, nu_t falling with strain) and the simulation caps keep nu
        usable; the fitter's refinement keeps n in the same [-2, 3]."""
        from dlsm.errors import InputError

        for k in PARAM_KEYS:
            v = getattr(self, k)
            try:
                finite = math.isfinite(v) and not isinstance(v, bool)
            except TypeError:
                finite = False
            if not finite:
                raise InputError(f"parameter {k} must be a finite number, found {str(v)[:40]}")
        if not 0 < self.K <= 1.0e6:
            raise InputError(f"K must lie in (0, 1e6]: E_i = K p_a (sigma3/p_a)^n is the initial modulus, positive and, "
                             f"at 1e6, already 100 GPa at p_a (stiffer than rock); found K = {self.K:g}")
        if not -2 <= self.n <= 3:
            raise InputError(f"n must lie in [-2, 3]: E_i grows as sigma3^n, soils give 0 to about 1.5, and n = 3 "
                             f"already spans 1e9 over 10-10000 kPa; found n = {self.n:g}")
        if not 1.0 <= self.pa_kpa <= 1.0e4:
            raise InputError(f"pa_kpa must lie in [1, 10000]: it is the atmospheric pressure in kPa (101.4), "
                             f"found {self.pa_kpa:g} (Pa or MPa?)")
        if not 0 <= self.phi_deg < 90:
            raise InputError(f"phi_deg must lie in [0, 90): q_f = (2 c cos(phi) + 2 sigma3 sin(phi))/(1 - sin(phi)) "
                             f"grows with sigma3 only there and is infinite at 90, found {self.phi_deg:g}")
        if not 0 <= self.c_kpa <= 1.0e6:
            raise InputError(f"c_kpa must lie in [0, 1e6]: a cohesion is a strength (1e6 kPa is 1 GPa), found {self.c_kpa:g}")
        if self.c_kpa == 0 and self.phi_deg == 0:
            raise InputError("c_kpa and phi_deg are both 0: the failure deviator q_f is then 0 at every sigma3")
        if not 0 < self.Rf <= 1:
            raise InputError(f"Rf must lie in (0, 1]: R_f = q_f/q_ult, failure comes at or before the hyperbola's "
                             f"asymptote, found {self.Rf:g}")

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "DCParams":
        """Build from a mapping with the keys of :data:`PARAM_KEYS` (``pa_kpa`` optional).

        Raises ``KeyError``/``ValueError`` on missing keys or non-numbers (callers reading user
        files turn those into :class:`dlsm.errors.InputError`), and the constructor's
        ``InputError`` on values outside their physical range.
        """
        missing = [k for k in PARAM_KEYS[:-1] if k not in d]
        if missing:
            raise KeyError(f"missing parameter(s): {', '.join(missing)}")
        vals = {}
        for k in PARAM_KEYS:
            if k not in d:
                continue
            v = d[k]
            shown = repr(v) if len(repr(v)) <= 40 else repr(v)[:37] + "..."
            if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                raise ValueError(f"parameter {k}: {shown} is not a number")
            try:
                vals[k] = float(v)
            except (ValueError, OverflowError):
                raise ValueError(f"parameter {k}: {shown} is not a number") from None
        return cls(**vals)


# Paper, Table 1 (automatic parameter acquisition; rockfill I, II from Dong et al. 2013,
# rockfill III from Fu et al. 2018).
TABLE1: dict[str, DCParams] = {
    "I": DCParams(174.8082, 37.9554, 3563.1893, 0.1837, 0.9135, 0.7329, 0.3794, 0.0258),
    "II": DCParams(133.2169, 38.1096, 4049.4563, 0.1601, 0.9242, 0.7868, 0.3837, 0.0197),
    "III": DCParams(55.9083, 33.0069, 975.2387, 0.1640, 0.9619, 0.2105, 0.0029, 0.1465),
}


@dataclass(frozen=True)
class DCSettings:
    """How the model is evaluated: Eq. 10 on/off and the caps that keep it usable.

    modified: apply the modified Poisson ratio (Eq. 10).
    beta, gamma, nu_star: Eq. 10 constants (paper: 0.08, 18, 0.42).
    sigma3_floor_kpa: smallest sigma3 used in E_i, q_f, nu_t (kPa). Default 0.1 p_a = 10.14 kPa:
        low enough not to touch any laboratory confinement, high enough that E_i stays a
        sensible fraction of its value at p_a (0.1**n, about 0.66 for n = 0.18) for particles
        that unload to zero or tension. (The paper's dam uses a 100 kPa *initial pressure*,
        which is a load, not this floor.)
    nu_cap: largest nu returned (0.49: k_n of Eq. 12 and the bulk modulus diverge at 0.5;
        Table 1's rockfill I and II give nu_t > 0.5 at 300 kPa). One setting for the material
        point, the FEM and the DLSM (whose volumetric model carries any nu < 0.5, dlsm.springs).
    nu_min: smallest nu returned (0: negative values from extrapolated G - F lg(sigma3/p_a)
        at high confinement are not physical for these soils).
    stress_level_max: cap on S = R_f q / q_f; 0.99 lies above R_f of all Table 1 materials, so
        the hyperbola is untouched up to q = q_f, and E_t >= 1e-4 E_i.
    """

    modified: bool = True
    beta: float = 0.08
    gamma: float = 18.0
    nu_star: float = 0.42
    sigma3_floor_kpa: float = 0.1 * PA_KPA
    nu_cap: float = 0.49
    nu_min: float = 0.0
    stress_level_max: float = 0.99

    def __post_init__(self) -> None:
        from dlsm.errors import InputError

        if not (0.0 < self.stress_level_max < 1.0):
            raise InputError(f"DC settings: stress_level_max must lie in (0, 1) (E_t = E_i (1 - S)^2 "
                             f"vanishes at S = 1), got {self.stress_level_max}")
        if not (self.nu_min < self.nu_cap < 0.5):
            raise InputError(f"DC settings: need nu_min < nu_cap < 0.5 (the bulk modulus "
                             f"E / (3 (1 - 2 nu)) diverges at 0.5), got {self.nu_min}, {self.nu_cap}")
        if not (0.0 <= self.nu_star < 0.5):
            raise InputError(f"DC settings: nu_star (Eq. 10) must lie in [0, 0.5), got {self.nu_star}")
        if not self.sigma3_floor_kpa > 0.0:
            raise InputError(f"DC settings: sigma3_floor_kpa must be > 0 (E_i = K p_a "
                             f"(sigma3/p_a)^n), got {self.sigma3_floor_kpa}")


# Slots of the packed parameter vector (float64) handed to numba kernels.
P_C = 0  # cohesion, kPa
P_SIN_PHI = 1
P_COS_PHI = 2
P_K = 3
P_N = 4
P_RF = 5
P_G = 6
P_F = 7
P_D = 8
P_PA = 9  # kPa
P_MODIFIED = 10  # 1.0 or 0.0
P_BETA = 11
P_GAMMA = 12
P_NU_STAR = 13
P_SIGMA3_FLOOR = 14  # kPa
P_NU_CAP = 15
P_NU_MIN = 16
P_S_MAX = 17
P_ELASTIC_E = 18  # kPa: > 0 marks a linear elastic zone in a Duncan-Chang run (constant tangent)
P_ELASTIC_NU = 19
N_PACKED = 20


def pack(params: DCParams, settings: DCSettings = DCSettings()) -> np.ndarray:
    """All parameters and settings in one float64 vector (slots ``P_*``) for :func:`dc_tangent`."""
    phi = math.radians(params.phi_deg)
    p = np.empty(N_PACKED, dtype=np.float64)
    p[P_C] = params.c_kpa
    p[P_SIN_PHI] = math.sin(phi)
    p[P_COS_PHI] = math.cos(phi)
    p[P_K] = params.K
    p[P_N] = params.n
    p[P_RF] = params.Rf
    p[P_G] = params.G
    p[P_F] = params.F
    p[P_D] = params.D
    p[P_PA] = params.pa_kpa
    p[P_MODIFIED] = 1.0 if settings.modified else 0.0
    p[P_BETA] = settings.beta
    p[P_GAMMA] = settings.gamma
    p[P_NU_STAR] = settings.nu_star
    p[P_SIGMA3_FLOOR] = settings.sigma3_floor_kpa
    p[P_NU_CAP] = settings.nu_cap
    p[P_NU_MIN] = settings.nu_min
    p[P_S_MAX] = settings.stress_level_max
    p[P_ELASTIC_E] = 0.0
    p[P_ELASTIC_NU] = 0.0
    return p


def pack_elastic(E_pa: float, nu: float) -> np.ndarray:
    """The packed vector of a linear elastic zone: :func:`dc_tangent` returns (E, nu) at any
    stress (a stiff foundation under a Duncan-Chang fill)."""
    p = np.zeros(N_PACKED, dtype=np.float64)  # only the two elastic slots are read
    p[P_ELASTIC_E] = float(E_pa) / 1000.0
    p[P_ELASTIC_NU] = float(nu)
    return p


_LOG10_E = 1.0 / math.log(10.0)


@numba.njit(cache=True)
def failure_q_kpa(sigma3_kpa: float, packed: np.ndarray) -> float:
    """Mohr-Coulomb deviator at failure q_f (kPa) at confinement sigma3 (kPa, not floored here)."""
    s = packed[P_SIN_PHI]
    return (2.0 * packed[P_C] * packed[P_COS_PHI] + 2.0 * sigma3_kpa * s) / (1.0 - s)


@numba.njit(cache=True)
def dc_tangent(sigma1_kpa: float, sigma3_kpa: float, packed: np.ndarray) -> tuple[float, float, int]:
    """Tangent modulus and Poisson ratio of the Duncan-Chang model at one stress state.

    sigma1_kpa >= sigma3_kpa: principal compressions in kPa (compression positive).
    packed: from :func:`pack`.
    Returns (E_t in kPa, nu (nu_t, or nu' of Eq. 10 when modified), flags bitmask of FLAG_*).
    Finite input always gives finite output.
    """
    if packed[P_ELASTIC_E] > 0.0:  # a linear elastic zone
        return packed[P_ELASTIC_E], packed[P_ELASTIC_NU], 0
    flags = 0
    pa = packed[P_PA]
    s3 = sigma3_kpa
    if not (s3 >= packed[P_SIGMA3_FLOOR]):  # also catches NaN
        s3 = packed[P_SIGMA3_FLOOR]
        flags |= FLAG_SIGMA3_FLOOR
    q = sigma1_kpa - sigma3_kpa
    if q < 0.0:
        q = 0.0
    log_s3 = math.log(s3 / pa)  # one logarithm serves Eqs. 3 and 4
    ei = packed[P_K] * pa * math.exp(packed[P_N] * log_s3)  # Eq. 3
    qf = failure_q_kpa(s3, packed)
    smax = packed[P_S_MAX]
    if qf > 0.0:
        level = packed[P_RF] * q / qf
    else:
        level = smax
    if level > smax:
        level = smax
        flags |= FLAG_STRESS_LEVEL_CAP
    one_m = 1.0 - level
    et = ei * one_m * one_m  # Eq. 2
    # Eq. 5: axial strain of the hyperbola at this q (with the capped stress level).
    eps1 = q / (ei * one_m)
    f = packed[P_G] - packed[P_F] * (log_s3 * _LOG10_E)  # Eq. 4: G - F log10(sigma3/pa)
    denom = 1.0 - packed[P_D] * eps1
    nu_cap = packed[P_NU_CAP]
    if denom <= 0.0:
        nu = nu_cap
        flags |= FLAG_NU_CAP
    else:
        nu = f / (denom * denom)  # Eq. 4
    if packed[P_MODIFIED] != 0.0:  # Eq. 10
        alpha = et / ei
        x = (alpha - packed[P_BETA]) * packed[P_GAMMA]
        if x > 700.0:
            w = 0.0
        else:
            w = 1.0 / (1.0 + math.exp(x))
        if nu > nu_cap:  # keep a diverging nu_t out of the mix
            nu = nu_cap
            flags |= FLAG_NU_CAP
        nu = (1.0 - w) * nu + w * packed[P_NU_STAR]
    if nu > nu_cap:
        nu = nu_cap
        flags |= FLAG_NU_CAP
    elif nu < packed[P_NU_MIN]:
        nu = packed[P_NU_MIN]
        flags |= FLAG_NU_FLOOR
    return et, nu, flags


@numba.njit(cache=True)
def _tangent_many(s1: np.ndarray, s3: np.ndarray, packed: np.ndarray, e_out, nu_out, fl_out) -> None:
    for i in range(s1.size):
        e, nu, fl = dc_tangent(s1[i], s3[i], packed)
        e_out[i] = e
        nu_out[i] = nu
        fl_out[i] = fl


class TangentModuli(NamedTuple):
    E_t_kpa: np.ndarray
    nu_t: np.ndarray
    flags: np.ndarray


def tangent_moduli(
    sigma1_kpa: ArrayLike,
    sigma3_kpa: ArrayLike,
    params: DCParams,
    settings: DCSettings = DCSettings(),
) -> TangentModuli:
    """Vectorised :func:`dc_tangent` (broadcasts its inputs; same numbers, kPa, compression positive)."""
    s1, s3 = np.broadcast_arrays(np.asarray(sigma1_kpa, float), np.asarray(sigma3_kpa, float))
    shape = s1.shape
    s1f = np.ascontiguousarray(s1).ravel()
    s3f = np.ascontiguousarray(s3).ravel()
    e = np.empty(s1f.size)
    nu = np.empty(s1f.size)
    fl = np.empty(s1f.size, dtype=np.int64)
    _tangent_many(s1f, s3f, pack(params, settings), e, nu, fl)
    return TangentModuli(e.reshape(shape), nu.reshape(shape), fl.reshape(shape))


def principal_material_kpa(stress_pa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sigma1_kpa, sigma3_kpa) from stress tensors in Pa, tension positive, shape (..., 3, 3).

    Returns compression-positive kPa: sigma1 = largest compression = -(smallest eigenvalue)/1000,
    sigma3 = smallest compression = -(largest eigenvalue)/1000. The tensor is symmetrised first.
    """
    s = np.asarray(stress_pa, dtype=float)
    if s.shape[-2:] != (3, 3):
        raise ValueError("stress_pa must have shape (..., 3, 3)")
    w = np.linalg.eigvalsh(0.5 * (s + np.swapaxes(s, -1, -2)))  # ascending
    return -w[..., 0] / 1000.0, -w[..., 2] / 1000.0


@numba.njit(cache=True)
def principal_material_kpa_sym(sxx: float, syy: float, szz: float, sxy: float, syz: float, sxz: float):
    """(sigma1_kpa, sigma3_kpa), compression positive, of a symmetric stress in Pa (tension
    positive) given by its six components: the contract's conversion (as
    dlsm.material.duncan_chang.principal_material_kpa: sigma1 = -(smallest eigenvalue)/1000,
    sigma3 = -(largest)/1000). Closed form (trigonometric); the smallest root comes from the
    largest through cos(phi + 2 pi/3) = -(cos(phi) + sqrt(3) sin(phi))/2, one cosine fewer."""
    p1 = sxy * sxy + syz * syz + sxz * sxz
    tr = (sxx + syy + szz) / 3.0
    if p1 == 0.0:
        lo = min(sxx, min(syy, szz))
        hi = max(sxx, max(syy, szz))
        return -lo / 1000.0, -hi / 1000.0
    a = sxx - tr
    b = syy - tr
    c = szz - tr
    p = math.sqrt((a * a + b * b + c * c + 2.0 * p1) / 6.0)
    det = a * (b * c - syz * syz) - sxy * (sxy * c - syz * sxz) + sxz * (sxy * syz - b * sxz)
    p3 = 2.0 * p * p * p
    if p3 <= 1e-300:  # deviator too small to resolve (p^3 underflows): hydrostatic
        return -tr / 1000.0, -tr / 1000.0
    r = det / p3
    if r <= -1.0:
        phi = math.pi / 3.0
    elif r >= 1.0:
        phi = 0.0
    else:
        phi = math.acos(r) / 3.0
    cp = math.cos(phi)
    sp = math.sqrt(max(0.0, 1.0 - cp * cp))  # phi in [0, pi/3]: sin >= 0
    hi = tr + 2.0 * p * cp
    lo = tr - p * (cp + math.sqrt(3.0) * sp)
    return -lo / 1000.0, -hi / 1000.0


def hyperbola_q_kpa(eps_axial: ArrayLike, sigma3_kpa: float, params: DCParams) -> np.ndarray:
    """Closed-form Eq. 1 of the model: q = eps/(a + b eps), a = 1/E_i(sigma3), b = R_f/q_f(sigma3).

    eps_axial: fractions, compression positive; returns kPa. No caps (sigma3 > 0 required).
    """
    eps = np.asarray(eps_axial, float)
    ei = params.K * params.pa_kpa * (sigma3_kpa / params.pa_kpa) ** params.n
    s = math.sin(math.radians(params.phi_deg))
    qf = (2 * params.c_kpa * math.cos(math.radians(params.phi_deg)) + 2 * sigma3_kpa * s) / (1 - s)
    return eps / (1.0 / ei + params.Rf / qf * eps)


def hyperbola_eps_vol(eps_axial: ArrayLike, sigma3_kpa: float, params: DCParams) -> np.ndarray:
    """Closed-form volumetric strain of the original model (no caps) at constant sigma3:
    lateral strain -eps3 = f eps1 / (1 - D eps1) (the integral of Eq. 4 along the test),
    f = G - F lg(sigma3/p_a); eps_vol = eps1 + 2 eps3 (fractions, > 0 = contraction)."""
    eps = np.asarray(eps_axial, float)
    f = params.G - params.F * math.log10(sigma3_kpa / params.pa_kpa)
    lateral = f * eps / (1.0 - params.D * eps)
    return eps - 2.0 * lateral
