"""Boundary conditions, loads and construction stages on a lattice's particle sets (SI).

Restraints act on velocity components (a restrained component moves with its prescribed
velocity, zero for fixed and roller supports). Loads are named force fields (N) that a
quasi-static increment scales by a factor; body loads (gravity, pseudo-static horizontal
acceleration lambda g) use the particles' physical masses, never the mass-scaled ones.
Pressure p > 0 pushes on a face (compression), i.e. the force is -p * area * outward normal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dlsm.bonds import BOND_ACTIVE, BOND_INACTIVE
from dlsm.errors import InputError
from dlsm.lattice import Lattice
from dlsm.memory import assign

G_STANDARD = 9.81  # m/s^2


@dataclass
class Load:
    """A named external load: per-particle force (surface loads, N) or acceleration (body
    loads, m/s^2, multiplied by the physical mass when applied)."""

    name: str
    idx: np.ndarray
    value: np.ndarray  # (len(idx), 3)
    per_mass: bool


@dataclass
class Conditions:
    """Restraints, loads, displacement controls and stages of one scene.

    fixed (N,3) bool restrained velocity components; v_presc (N,3) m/s their velocities;
    loads: name -> Load; factors: name -> current load factor (1 when added);
    controls: name -> (particle indices, component) displacement-controlled DOFs;
    stages: name -> particle indices placed by :func:`activate` (staged construction).
    """

    lattice: Lattice
    fixed: np.ndarray = None  # type: ignore[assignment]
    v_presc: np.ndarray = None  # type: ignore[assignment]
    loads: dict[str, Load] = field(default_factory=dict)
    factors: dict[str, float] = field(default_factory=dict)
    controls: dict[str, tuple[np.ndarray, int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        N = self.lattice.n_particles
        if self.fixed is None:
            self.fixed = np.zeros((N, 3), dtype=np.bool_)
        if self.v_presc is None:
            self.v_presc = np.zeros((N, 3))

    # -- particle sets -----------------------------------------------------------------------
    def set(self, name: str) -> np.ndarray:
        try:
            return self.lattice.sets[name]
        except KeyError:
            raise InputError(f"conditions: no particle set {name!r} (have {sorted(self.lattice.sets)})") from None

    @staticmethod
    def _components(components) -> list[int]:
        comps = [components] if isinstance(components, (int, np.integer)) else list(components)
        for c in comps:
            if c not in (0, 1, 2):
                raise InputError(f"conditions: component must be 0, 1 or 2, got {c}")
        return comps

    # -- restraints --------------------------------------------------------------------------
    def fix(self, set_name: str, components=(0, 1, 2)) -> None:
        """Hold the given velocity components of a set at zero (a fixed support)."""
        idx = self.set(set_name)
        for c in self._components(components):
            self.fixed[idx, c] = True
            self.v_presc[idx, c] = 0.0

    def fix_particles(self, idx: np.ndarray, components=(0, 1, 2)) -> None:
        """As :meth:`fix`, for explicit particle indices (point restraints)."""
        idx = np.asarray(idx, dtype=np.int64)
        for c in self._components(components):
            self.fixed[idx, c] = True
            self.v_presc[idx, c] = 0.0

    def roller(self, set_name: str, axis: int) -> None:
        """A roller: the set cannot move along ``axis`` but slides freely in the other two."""
        self.fix(set_name, (axis,))

    def prescribe_velocity(self, set_name: str, component: int, velocity_m_s: float) -> None:
        """Move a component of a set with a constant velocity (dynamic displacement control)."""
        idx = self.set(set_name)
        (c,) = self._components(component)
        self.fixed[idx, c] = True
        self.v_presc[idx, c] = float(velocity_m_s)

    def displacement_control(self, name: str, set_name: str, component: int) -> None:
        """Register a displacement-controlled DOF group: quasi-static increments give its target
        displacement (m); it is restrained (its reaction is measured) at all times."""
        idx = self.set(set_name)
        (c,) = self._components(component)
        self.fixed[idx, c] = True
        self.controls[name] = (idx, c)

    # -- loads -------------------------------------------------------------------------------
    def _add(self, load: Load) -> None:
        if load.name in self.loads:
            raise InputError(f"conditions: load {load.name!r} defined twice")
        self.loads[load.name] = load
        self.factors[load.name] = 1.0

    def pressure(self, face: str, p_pa: float, name: str | None = None) -> None:
        """Pressure p_pa (Pa, > 0 pushes inward) on a face set, as forces -p A_i n_i from each
        boundary particle's tributary area A_i (Lattice.set_area) and outward normal."""
        idx = self.set(face)
        if face not in self.lattice.set_area or face not in self.lattice.set_normal:
            raise InputError(f"conditions: set {face!r} is not a face (no tributary areas)")
        f = -float(p_pa) * self.lattice.set_area[face][:, None] * self.lattice.set_normal[face]
        self._add(Load(name or f"pressure:{face}", idx, f, False))

    def traction(self, face: str, t_pa, name: str | None = None) -> None:
        """Traction vector t_pa (Pa, 3 components) on a face set, as forces t A_i."""
        idx = self.set(face)
        if face not in self.lattice.set_area:
            raise InputError(f"conditions: set {face!r} is not a face (no tributary areas)")
        t = np.asarray(t_pa, dtype=float).reshape(3)
        f = self.lattice.set_area[face][:, None] * t[None, :]
        self._add(Load(name or f"traction:{face}", idx, f, False))

    def point_force(self, idx: np.ndarray, force_n, name: str) -> None:
        """A force (N, 3 components) on each of the given particles."""
        idx = np.asarray(idx, dtype=np.int64)
        f = np.tile(np.asarray(force_n, dtype=float).reshape(1, 3), (idx.size, 1))
        self._add(Load(name, idx, f, False))

    def body_acceleration(self, accel_m_s2, name: str, set_name: str | None = None) -> None:
        """A body force m_i a on every particle (or a set's), physical mass."""
        idx = np.arange(self.lattice.n_particles) if set_name is None else self.set(set_name)
        a = np.tile(np.asarray(accel_m_s2, dtype=float).reshape(1, 3), (idx.size, 1))
        self._add(Load(name, idx, a, True))

    def gravity(self, g_m_s2: float = G_STANDARD, axis: int = 2, name: str = "gravity") -> None:
        """Gravity g along -axis (the vertical axis, z by default)."""
        a = np.zeros(3)
        a[axis] = -float(g_m_s2)
        self.body_acceleration(a, name)

    def pseudo_static(self, lam: float, axis: int = 0, g_m_s2: float = G_STANDARD,
                      name: str = "seismic") -> None:
        """Pseudo-static horizontal acceleration lambda g along +axis (seismic coefficient)."""
        a = np.zeros(3)
        a[axis] = float(lam) * float(g_m_s2)
        self.body_acceleration(a, name)

    # -- applying to a state -----------------------------------------------------------------
    def external_force(self, mass: np.ndarray, active: np.ndarray) -> np.ndarray:
        """(N,3) external force with the current factors; zero on unplaced particles."""
        f = np.zeros((self.lattice.n_particles, 3))
        for name, load in self.loads.items():
            k = self.factors[name]
            if k == 0.0:
                continue
            val = load.value * (mass[load.idx][:, None] if load.per_mass else 1.0)
            np.add.at(f, load.idx, k * val)
        f[~active] = 0.0
        return f

    def apply(self, state) -> None:
        """Write restraints and external forces into a :class:`dlsm.state.State`."""
        assign(state.dof_fixed, self.fixed)
        assign(state.v_presc, self.v_presc)
        assign(state.fext, self.external_force(state.mass, state.active))


def activate(state, idx: np.ndarray) -> int:
    """Place particles (staged construction): they become active at rest with zero displacement
    (displacements of a new group count from its placement), and every bond between two placed
    particles that was waiting becomes active with zero force and its current normal deformation
    as reference (so fracture counts from placement too). Returns the number of new bonds."""
    idx = np.asarray(idx, dtype=np.int64)
    new = idx[~state.active[idx]]
    state.active[new] = True
    state.u[new] = 0.0
    state.v[new] = 0.0
    bi, bj = state.bond_i, state.bond_j
    wake = (state.bond_state == BOND_INACTIVE) & state.active[bi] & state.active[bj]
    b = np.nonzero(wake)[0]
    state.bond_state[b] = BOND_ACTIVE
    state.fn[b] = 0.0
    state.fs[b] = 0.0
    n0 = state.lattice.bond_rows(b)[:, :3]
    state.un_ref[b] = np.einsum("ij,ij->i", n0, state.u[bj[b]] - state.u[bi[b]])
    state.refresh_geometry()
    return int(b.size)
