"""The numba kernels of the DLSM engine, over flat arrays (struct of arrays, CSR lists).

- :mod:`dlsm.kernels.step`: what one explicit step runs (Eqs. 11-25): the least-squares local
  strain, bond forces and breakage, per-particle force sum, fabric stress, Duncan-Chang update
  and integration, and the bond-geometry tables they read;
- :mod:`dlsm.kernels.assembly`: the implicit solver's matrices (the lattice stiffness K over
  its two-hop pattern, the one-hop spring matrix of the matrix-free preconditioner);
- :mod:`dlsm.kernels.diagnostics`: the stability bound of the time step, the unbalanced-force
  ratio, energies and momentum, principal stresses, and the central-spring benchmark baseline.

Only :mod:`dlsm.operations` (the engine's named operations) and the implicit assembly call
them. Conventions (mechanics, SI): tension positive, Pa, m, kg, s. Bonds are ``b = (i, j)``
with ``i < j`` and unit vector ``n`` from i to j (initial geometry: small strain, like the FEM
reference). ``u_n > 0`` is elongation, ``F_n > 0`` tension; the force a bond puts on its
particle i is ``+(F_n n + F_s)`` and on j ``-(F_n n + F_s)``. Symmetric tensors are 6
components ``xx, yy, zz, xy, yz, xz``. Bond states: :mod:`dlsm.bonds`.

Determinism: every parallel loop writes only its own particle's or bond's entries; particle
sums are gathered over the CSR neighbour list (no scatter, no atomics) and reductions over
particles run serially or per fixed block, so results are bit-identical for any number of
threads. Of ``fastmath`` only ``contract`` is on (a * b + c may become one fused multiply-add,
decided at compile time, the same for every thread; no reassociation, NaN and inf kept).
"""

import numba

JIT = dict(cache=True, fastmath={"contract"})  # the options of every kernel


@numba.njit(inline="always", **JIT)
def sym_mul(a, p, x0, x1, x2):
    """(A_p x) for the symmetric 3x3 A stored as a[p] = (xx, yy, zz, xy, yz, xz)."""
    return (a[p, 0] * x0 + a[p, 3] * x1 + a[p, 5] * x2,
            a[p, 3] * x0 + a[p, 1] * x1 + a[p, 4] * x2,
            a[p, 5] * x0 + a[p, 4] * x1 + a[p, 2] * x2)


@numba.njit(inline="always", **JIT)
def bond_vector(tab, r):
    """d = l0 m of a bond-geometry row tab[r] = (m, +-l0) (m the unit vector seen from the
    row's particle): the bond's initial vector, m."""
    L = abs(tab[r, 3])
    return L * tab[r, 0], L * tab[r, 1], L * tab[r, 2]


@numba.njit(inline="always", **JIT)
def corner_sign(a):
    """The sign vector s = 2 c - 1 of cube corner a = 4 c_x + 2 c_y + c_z (Lattice.cells)."""
    return 2.0 * (a >> 2) - 1.0, 2.0 * ((a >> 1) & 1) - 1.0, 2.0 * (a & 1) - 1.0


@numba.njit(inline="always", **JIT)
def cube_modulus(cells, c, kv_p):
    """K_c (Pa): the mean volumetric modulus K_v of cube c's eight corners (Lattice.cells)."""
    K = 0.0
    for b in range(8):
        K += kv_p[cells[c, b]]
    return 0.125 * K
