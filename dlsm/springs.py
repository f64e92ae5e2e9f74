"""A particle's micro-constants from its (tangent) E and nu: the pair springs of Eqs. 12 and 20
and, above nu = 1/4, the volumetric modulus that carries the rest of the bulk stiffness.

The paper's lattice (Eqs. 12, 20) matches the strain energy of an isotropic set of normal and
shear springs: nu = (k_n - k_s) / (4 k_n + k_s), so k_s < 0 for nu > 1/4, and such a lattice is
not stable once neighbour stiffnesses differ strongly or bonds break. The volumetric model keeps
k_n > 0 and k_s >= 0: the pair springs carry nu_b = min(nu, 1/4) at the particle's shear modulus
G = E / (2 (1 + nu)), and a per-particle energy 1/2 K_v V' eps_v^2 (eps_v the trace of the
particle's least-squares strain) carries K_v = K - K_pair >= 0, K = E / (3 (1 - 2 nu)). Every
term is then positive semi-definite. At nu <= 1/4 it is the paper's lattice exactly (K_v = 0).
Derivation and measurements: docs/model.md, "Poisson ratios above 0.25".
"""

from __future__ import annotations

import numba

NU_PAIR_MAX = 0.25  # the largest nu pair springs carry with k_s >= 0 (Eq. 20)


@numba.njit(cache=True)
def spring_constants(E: float, nu: float, alpha3d: float) -> tuple[float, float]:
    """Normal and shear spring constants of one particle (Eqs. 12, 20; a bond takes the mean of
    its two particles' values). E in Pa and alpha3d = sum(l0**2)/V in 1/m give k in N/m.

    k_n = 3 E / (alpha (1 - 2 nu)), k_s = 3 (1 - 4 nu) E / (alpha (1 + nu)(1 - 2 nu)); k_s < 0
    for nu > 1/4. Requires -1 < nu < 0.5.
    """
    kn = 3.0 * E / (alpha3d * (1.0 - 2.0 * nu))  # Eq. 12
    ks = 3.0 * (1.0 - 4.0 * nu) * E / (alpha3d * (1.0 + nu) * (1.0 - 2.0 * nu))  # Eq. 20
    return kn, ks


@numba.njit(cache=True)
def particle_constants(E: float, nu: float, alpha3d: float, volumetric: bool) -> tuple[float, float, float]:
    """(k_n, k_s in N/m, K_v in Pa) of one particle. ``volumetric`` False: the paper's springs
    at (E, nu), K_v = 0. True: nu <= 1/4 gives the same; above it the pair springs of nu_b = 1/4
    at the shear modulus G = E / (2 (1 + nu)), i.e. E_b = 2 G (1 + 1/4), so k_n = 6 E_b / alpha
    and k_s = 0 (Eqs. 12, 20), and K_v = E / (3 (1 - 2 nu)) - E_b / (3 (1 - 2 nu_b))."""
    if not volumetric or nu <= NU_PAIR_MAX:
        kn, ks = spring_constants(E, nu, alpha3d)
        return kn, ks, 0.0
    e_b = 1.25 * E / (1.0 + nu)  # 2 G (1 + nu_b)
    kn, ks = spring_constants(e_b, NU_PAIR_MAX, alpha3d)
    kv = E / (3.0 * (1.0 - 2.0 * nu)) - e_b / (3.0 * (1.0 - 2.0 * NU_PAIR_MAX))
    return kn, ks, kv
