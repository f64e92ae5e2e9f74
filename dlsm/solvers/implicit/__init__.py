"""Implicit quasi-static DLSM: the lattice's tangent stiffness K (the exact Jacobian of the
explicit force function) solved with GMRES + GAMG, assembled or matrix-free.

- :mod:`.assembly`: K's pattern and values, the spring matrix, :class:`KOperator`;
- :mod:`.multigrid`: the matrix-free path's two-level geometric multigrid on a grid lattice;
- :mod:`.linear_system`: :class:`LinearSystem` (PETSc, reuse between solves, MPI rows);
- :mod:`.driver`: :func:`quasi_static`, :func:`equilibrium_step`, breakage events.
"""

from dlsm.solvers.implicit.assembly import (DROP_BELOW, MATRIX_FREE_ABOVE_BYTES, KOperator,
                                            assembled_bytes, rigid_body_modes, solver_fixed,
                                            stiffness_matrix, stiffness_pattern, stiffness_values)
from dlsm.solvers.implicit.driver import (ImplicitSettings, ImplicitStats, ImplicitStep,
                                          bond_normal_deformation, break_bonds,
                                          equilibrium_step, force_sum, linear_system_for,
                                          overloaded_bonds, quasi_static)
from dlsm.solvers.implicit.linear_system import LinearSystem, LinearSystemSettings

__all__ = ["DROP_BELOW", "MATRIX_FREE_ABOVE_BYTES", "KOperator", "assembled_bytes",
           "rigid_body_modes", "solver_fixed", "stiffness_matrix", "stiffness_pattern",
           "stiffness_values", "ImplicitSettings", "ImplicitStats", "ImplicitStep",
           "bond_normal_deformation", "break_bonds", "equilibrium_step", "force_sum",
           "linear_system_for", "overloaded_bonds", "quasi_static", "LinearSystem", "LinearSystemSettings"]
