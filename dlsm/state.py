"""Engine state (struct of arrays) and the settings that drive it.

SI units, mechanics convention (tension positive) throughout; the Duncan-Chang material works in
compression-positive kPa and the switch happens in one place
(:func:`dlsm.material.duncan_chang.principal_material_kpa_sym`, called by the DC update of
:func:`dlsm.kernels.step.particle_update`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np

from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN, BOND_INACTIVE
from dlsm.errors import InputError
from dlsm.kernels import step
from dlsm.lattice import Lattice
from dlsm.layout import SERIAL
from dlsm.memory import LARGE_BUILD_PARTICLES, release_freed
from dlsm.material.duncan_chang import pack, pack_elastic
from dlsm.material.models import (
    DCMaterial,
    ElasticMaterial,
    Material,
    Zoned,
    has_dc,
    top_nu,
    zones,
)
from dlsm.operations import update_stress_and_tangent
from dlsm.springs import NU_PAIR_MAX, particle_constants
from dlsm.surface import SurfaceTables, surface_tables



@dataclass(frozen=True)
class EngineSettings:
    """How the explicit engine steps.

    form: "incremental" (Eqs. 11, 17: forces from velocities x dt, the DC-DLSM form) or "total"
        (forces from displacements; linear elastic only, the cross-check of the incremental form).
    chi: local non-viscous damping constant (Eq. 23); 0 for undamped dynamics.
    dt_safety: time step = dt_safety * min_i sqrt(m_i / K_i), K_i = sum over i's bonds of
        (k_n + |k_s|) (N/m).
    dc_interval: run the DC update (stress -> E_t, nu_t -> k_n, k_s) every this many steps.
    fracture: check bond breakage (u_n >= un_star_m, Eq. 11); off unless the scene asks.
    un_star_m: ultimate normal deformation u_n* (m) when fracture is on.
    check_interval: steps between unbalanced-force checks and time-step re-evaluation.
    alpha_mode: the lattice coefficient alpha_3D of Eqs. 12, 20. "bulk" (default): Eq. 13 for a
        fully coordinated particle, sum over its bonds of l0^2 / (2 V'), i.e. sum(l0^2)/V of the
        infinite lattice (15/h for simple cubic with 18 neighbours); the fabric stress of interior
        particles then equals the continuum stress exactly (patch test). "global": Eq. 13 as
        printed, sum(l0^2)/V over the finite model (Lattice.alpha3d); the missing surface bonds
        make it smaller, so the interior is too stiff by alpha_bulk/alpha_global (1.21 for 10^3
        particles, 1.10 for 20^3).
    parallel_min_particles: lattices smaller than this step on one numba thread (the results
        are bit-identical for any thread count; small kernels only pay the threads' barrier,
        which is ruinous on a busy machine).
    shear_model: how a particle's nu above 1/4 reaches the lattice (dlsm.springs).
        "volumetric" (default): pair springs at nu_b = min(nu, 1/4) (k_s >= 0) plus the
        per-particle volumetric energy 1/2 K_v V' eps_v^2; stable for 0 <= nu < 0.5 under any
        stiffness contrast and with broken bonds, the paper's lattice where nu <= 1/4. "paper":
        Eqs. 12 and 20 at any nu (k_s < 0 above 1/4), stable only with mild contrast and
        below NU_STABLE_MAX: kept to reproduce the paper and see where it breaks.
    """

    form: str = "incremental"
    chi: float = 0.6
    dt_safety: float = 0.5
    dc_interval: int = 1
    fracture: bool = False
    un_star_m: float | None = None
    check_interval: int = 50
    alpha_mode: str = "bulk"
    parallel_min_particles: int = 20000
    shear_model: str = "volumetric"

    def __post_init__(self) -> None:
        if self.form not in ("incremental", "total"):
            raise InputError(f"engine settings: form must be 'incremental' or 'total', got {self.form!r}")
        if not (0.0 <= self.chi < 1.0):
            raise InputError(f"engine settings: chi must lie in [0, 1), got {self.chi}")
        if not (0.0 < self.dt_safety <= 1.0):
            raise InputError(f"engine settings: dt_safety must lie in (0, 1], got {self.dt_safety}")
        if self.dc_interval < 1 or self.check_interval < 1:
            raise InputError("engine settings: dc_interval and check_interval must be >= 1")
        if self.alpha_mode not in ("bulk", "global"):
            raise InputError(f"engine settings: alpha_mode must be 'bulk' or 'global', got {self.alpha_mode!r}")
        if self.shear_model not in ("volumetric", "paper"):
            raise InputError(f"engine settings: shear_model must be 'volumetric' or 'paper', got {self.shear_model!r}")
        if self.fracture and not (self.un_star_m is not None and self.un_star_m > 0):
            raise InputError(f"engine settings: fracture needs un_star_m > 0, got {self.un_star_m}")


# The paper's lattice (shear_model "paper", k_s < 0 above nu = 1/4) with uniform stiffness:
# statically stable up to NU_STABLE_MAX, undamped dynamics free of flutter up to NU_DYNAMIC_MAX
# (eigenvalues of the linearised stiffness; neighbour stiffness contrast and broken bonds lower
# both). Measured: docs/measurements.md, lattice stability. The volumetric model needs neither.
NU_STABLE_MAX = 0.44
NU_DYNAMIC_MAX = 0.33


@dataclass
class State:
    """All arrays the explicit engine reads and writes (struct of arrays, SI).

    Particles (N): u (N,3) displacement since placement, m; v (N,3) velocity, m/s (at the half
    step: the velocity that moved u to its current value); force (N,3) net force of the last step
    (bonds + external), N; fext (N,3) external force, N; mass (N,) physical mass, kg;
    m_inert (N,) inertial mass (mass-scaled in quasi-static runs), kg; volume (N,) V', m^3;
    strain (N,6) local strain rate (1/s, incremental) or strain (total; the implicit solver:
    the last increment's strain), tension +;
    stress (N,6) fabric stress (Eq. 24), Pa, tension +; E_t (N,) Pa, nu_t (N,); kn_p, ks_p (N,)
    particle spring constants (Eqs. 12, 20; a bond takes the mean of its two particles'), N/m;
    kv_p (N,) volumetric modulus K_v, Pa, pvol (N,) volumetric stress P = K_v eps_v (incremental),
    Pa, tension +, cell_p (C,) the same per cube of a node lattice (Lattice.cells; pvol is then
    the mean of a particle's cubes), vscale (N,) the volumetric force terms' 1-norm sum, N (dlsm.springs; they
    only act where :attr:`volumetric`); dc_flags (N,) int32 the last DC call's cap flags; active (N,) bool (placed);
    ainv (N,6) inverse least-squares matrix; dof_fixed (N,3) bool, v_presc (N,3) m/s.
    Bonds (B): their initial unit vectors and lengths (m) are the lattice's
    (Lattice.geometry, a table of distinct rows and a code per bond); bforce (B,4) =
    (F_n, F_s) normal force (N, tension +) and shear force vector (N), also as the views fn (B,)
    and fs (B,3); bond_state (B,) int8 (dlsm.bonds); just_broken (B,) uint8, 1 for a bond broken since the last
    dlsm.operations.release_broken, 2 after it; un_ref (B,) normal deformation at placement, m; un_star (B,) m.
    surface_stress (N,6) Pa, the Eq. 24 share of the stencil bonds a surface particle lacks
    under its own strain, included in stress (dlsm.surface; zero inside the solid).
    packed (M, N_PACKED): each zone's material for the DC update (dlsm.material.duncan_chang.pack;
    pack_elastic for an elastic zone); zone (N,) int32 each particle's row of it.
    alpha3d: the alpha_3D the springs use (1/m, see EngineSettings.alpha_mode);
    time (s), steps (int), dt (s); mass_scaling: largest m_inert / m of the last scaling.
    """

    lattice: Lattice
    material: Material
    settings: EngineSettings
    packed: np.ndarray
    zone: np.ndarray
    u: np.ndarray
    v: np.ndarray
    force: np.ndarray
    fext: np.ndarray
    mass: np.ndarray
    m_inert: np.ndarray
    volume: np.ndarray
    strain: np.ndarray
    stress: np.ndarray
    E_t: np.ndarray
    nu_t: np.ndarray
    kn_p: np.ndarray
    ks_p: np.ndarray
    kv_p: np.ndarray
    pvol: np.ndarray
    cell_p: np.ndarray
    vscale: np.ndarray
    dc_flags: np.ndarray
    active: np.ndarray
    ainv: np.ndarray
    dof_fixed: np.ndarray
    v_presc: np.ndarray
    bond_w: np.ndarray
    bforce: np.ndarray
    bond_state: np.ndarray
    un_ref: np.ndarray
    un_star: np.ndarray
    just_broken: np.ndarray
    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    nbr_bond: np.ndarray
    bond_i: np.ndarray
    bond_j: np.ndarray
    surface_stress: np.ndarray
    alpha3d: float = 0.0
    time: float = 0.0
    steps: int = 0
    dt: float = 0.0
    mass_scaling: float = 1.0
    extra: dict = field(default_factory=dict)
    layout: object = SERIAL  # dlsm.layout: one process, or an MPI rank's part of the lattice

    @property
    def fn(self) -> np.ndarray:
        """(B,) normal bond force, N, tension positive (a view of bforce)."""
        return self.bforce[:, 0]

    @property
    def fs(self) -> np.ndarray:
        """(B,3) shear bond force vector, N (a view of bforce)."""
        return self.bforce[:, 1:4]

    @property
    def is_dc(self) -> bool:
        """Whether any zone is Duncan-Chang (the tangent follows the stress)."""
        return has_dc(self.material)

    @property
    def volumetric(self) -> bool:
        """Whether the volumetric term can carry stiffness: shear_model "volumetric" and a
        material whose nu can exceed 1/4 (elastic nu, or the DC cap)."""
        return self.settings.shear_model == "volumetric" and top_nu(self.material) > NU_PAIR_MAX

    @property
    def surface(self) -> SurfaceTables:
        """The surface codes and operators of the current active bonds (dlsm.surface), kept
        current by :meth:`refresh_geometry`."""
        return self.__dict__["_surface"]

    @property
    def cubes(self) -> bool:
        """Whether the volumetric energy is carried by the lattice's cubes (a node lattice,
        Lattice.cells) rather than by each particle's least-squares strain."""
        return self.lattice.cells.shape[0] > 0

    @property
    def cell_alive(self) -> np.ndarray:
        """(C,) bool: the cubes whose corners are all placed and none cracked (they carry the
        volumetric energy), kept current by :meth:`refresh_geometry`."""
        return self.__dict__["_cell_alive"]

    @property
    def cracked(self) -> np.ndarray:
        """Indices of the particles that have lost a bond to breakage (sorted): they carry no
        volumetric energy (K_v = 0, P = 0; dlsm.operations.release_broken), kept current by
        :meth:`refresh_geometry`."""
        return self.__dict__["_cracked"]

    @property
    def n_particles(self) -> int:
        return int(self.u.shape[0])

    @property
    def n_bonds(self) -> int:
        return int(self.bforce.shape[0])

    def bond_stiffness(self) -> tuple[np.ndarray, np.ndarray]:
        """(k_n, k_s) per bond, N/m: the mean of its two particles' values (Eqs. 12, 20) times
        the bond's weight."""
        return (0.5 * (self.kn_p[self.bond_i] + self.kn_p[self.bond_j]) * self.bond_w,
                0.5 * (self.ks_p[self.bond_i] + self.ks_p[self.bond_j]) * self.bond_w)

    def stress_tensor(self) -> np.ndarray:
        """(N, 3, 3) fabric stress, Pa, tension positive."""
        s = self.stress
        return np.stack([np.stack([s[:, 0], s[:, 3], s[:, 5]], -1),
                         np.stack([s[:, 3], s[:, 1], s[:, 4]], -1),
                         np.stack([s[:, 5], s[:, 4], s[:, 2]], -1)], -2)

    def n_broken(self) -> int:
        return int(np.count_nonzero(self.bond_state == BOND_BROKEN))

    def geometry_codes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(btab (T,4), bcode (B,), ctab (2T+1,4), ccode (2B,)): the bond geometry as a table of
        its distinct rows (n, l0) of bond b == btab[bcode[b]] and (s n, s l0) of CSR entry k ==
        ctab[ccode[k]] bit for bit, for every kernel that reads bond geometry (the explicit
        step's, the implicit assembly's, dlsm.surface's); ctab's last row is zeros, the
        code of a dead entry in :meth:`entry_geometry`. The lattice's table and uint8 codes
        (Lattice.geometry: a regular lattice has 9 rows); a geometry with more rows than a
        table holds gets the rows themselves (bcode = b). Derived from the lattice's geometry
        and the CSR lists, which never change: built once, cached (not part of the saved
        state)."""
        geo = self.lattice.geometry()
        key = (geo[0], self.nbr_idx, self.nbr_bond)
        cached = self.__dict__.get("_geometry_codes")
        if cached is not None and all(a is b for a, b in zip(cached[0], key)):
            return cached[1]
        btab, bcode = geo
        if bcode is not None:
            t_n = btab.shape[0]
            ccode = np.zeros(self.nbr_idx.shape[0], dtype=np.uint8)
        else:  # a general geometry: every bond its own row
            t_n = btab.shape[0]
            bcode = np.arange(t_n, dtype=np.int64)
            ccode = np.zeros(self.nbr_idx.shape[0], dtype=np.int64)
        ctab = np.ascontiguousarray(np.concatenate([btab, -btab, np.zeros((1, 4))]))
        step.csr_codes(self.nbr_ptr, self.nbr_idx, self.nbr_bond, bcode, t_n, ccode)
        codes = (btab, bcode, ctab, ccode)
        self.__dict__["_geometry_codes"] = (key, codes)
        return codes

    def bond_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """(bcode, btab) of :meth:`geometry_codes`: the bond kernels' geometry arguments."""
        btab, bcode, _, _ = self.geometry_codes()
        return bcode, btab

    def entry_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """(live ccode, ctab): :meth:`geometry_codes`' entry codes with every entry whose bond
        is not active set to ctab's last row (zeros), the per-particle kernels' arguments (they
        skip that row instead of reading bond_state). Kept current by :meth:`refresh_geometry`,
        which every change of bond_state calls (as it must for ainv)."""
        return self._entry_codes(refill=False)

    def _entry_codes(self, refill: bool) -> tuple[np.ndarray, np.ndarray]:
        """(live ccode, ctab), made if there is none for the current codes, refilled from
        bond_state if ``refill`` (in place: callers may hold the array)."""
        _, _, ctab, ccode = self.geometry_codes()
        live = self.__dict__.get("_live_codes")
        if live is None or live.shape != ccode.shape or live.dtype != ccode.dtype:
            live = np.empty_like(ccode)
            self.__dict__["_live_codes"] = live
            refill = True
        if refill:
            step.csr_live_codes(self.nbr_bond, self.bond_state, ccode, ctab.shape[0] - 1, live)
        return live, ctab

    def volumetric_work(self) -> tuple[np.ndarray, np.ndarray]:
        """Scratch of the volumetric force pass (kernels.step.volumetric_force): T_p = V_p P_p
        A_p^-1 (N,6) and the force (N,3); (0,6) and (0,3) where the state is not volumetric,
        T (0,6) on a node lattice (kernels.step.cube_force needs none)."""
        w = self.__dict__.get("_volumetric_work")
        if w is None:
            n = self.n_particles if self.volumetric else 0
            nt = 0 if self.cubes else n  # a node lattice's force comes from its cubes
            w = self.__dict__["_volumetric_work"] = (np.zeros((nt, 6)), np.zeros((n, 3)))
        return w

    def _follow_placed_cubes(self) -> None:
        """A node lattice in staged construction: its cubes count from their placement (all 8
        corners placed), so a layer's temporary top is a surface: the bonds' weights, the
        particles' volumes and masses (and inertial masses) are those of the placed cubes.
        Once everything is placed they are the lattice's own."""
        lat = self.lattice
        n_active = int(np.count_nonzero(self.active))
        if self.__dict__.get("_placed_count") == n_active:  # placement only adds: unchanged
            return
        self.__dict__["_placed_count"] = n_active
        placed = np.all(self.active[lat.cells], axis=1)
        cubes = np.empty(self.n_particles)
        step.placed_cube_shares(self.bond_i, self.bond_j, lat.l0, float(lat.spacing), lat.pcell,
                                lat.cells, lat.cell_fraction, placed, self.bond_w, cubes)
        vol = cubes * (float(lat.spacing) ** 3 / 8.0)
        has = vol > 0.0
        rho = self.density
        old = self.mass.copy()
        self.volume[has] = vol[has]
        self.volume[~has] = lat.volume[~has]  # unplaced (or cubeless) particles: the lattice's own
        self.mass[:] = rho * self.volume
        scale = np.divide(self.mass, old, out=np.ones_like(old), where=old > 0)
        self.m_inert *= scale

    @property
    def density(self) -> np.ndarray:
        """(N,) kg/m^3: each particle's mass over its volume (constant: both follow the
        placed cubes of a node lattice)."""
        d = self.__dict__.get("_density")
        if d is None:
            d = self.__dict__["_density"] = self.mass / self.volume
        return d

    def refresh_geometry(self) -> None:
        """After breakage/activation: the live entry codes, every particle's inverse
        least-squares matrix and the surface tables (updated in place, the tables replaced)."""
        if self.cubes:  # weights and volumes first: the surface tables read them
            self._follow_placed_cubes()
        self._entry_codes(refill=True)
        step.ls_inverse(self.nbr_ptr, self.nbr_bond, *self.bond_geometry(), self.bond_state,
                        self.bond_w, self.ainv)
        self.__dict__["_surface"] = surface_tables(self)
        broken = self.bond_state == BOND_BROKEN
        self.__dict__["_cracked"] = np.union1d(self.bond_i[broken], self.bond_j[broken])
        cells = self.lattice.cells
        ok = self.active.copy()
        ok[self.__dict__["_cracked"]] = False
        self.__dict__["_cell_alive"] = np.ascontiguousarray(np.all(ok[cells], axis=1))


def bulk_alpha3d(lattice: Lattice) -> float:
    """Eq. 13 for a fully coordinated particle of ``lattice``'s kind (18-neighbour simple
    cubic, its spacing and boundary), 1/m: the sum over the bonds of the centre particle of a
    3^3 box of w l0^2 / (2 V') (15/h to round-off). One particle's sum, not a mean over the
    lattice's interior, so that a whole lattice and every rank's part of it give the same
    value bit for bit."""
    from dlsm.lattice import cubic_box_lattice

    box = cubic_box_lattice((3, 3, 3), lattice.spacing, lattice.boundary)
    wl2 = box.bond_weight * box.l0 ** 2
    centre = 13  # (1, 1, 1) in C order
    s = np.sum(wl2[box.bond_i == centre]) + np.sum(wl2[box.bond_j == centre])
    return float(s / (2.0 * box.volume[centre]))


def zone_of_particles(lattice: Lattice, material: Material) -> np.ndarray:
    """(N,) int32: each particle's zone (row of :func:`zones`); a Zoned material's groups must
    be particle sets (regions) of the lattice that together hold every particle. On a node
    lattice the nodes on a material interface take the softest material of their cubes' corners:
    a bond then carries the material of the cubes it lies in on the soft side, and the stiff
    side's cubes next to the interface are the softened ones (they carry the least strain)."""
    N = lattice.n_particles
    if not isinstance(material, Zoned):
        return np.zeros(N, dtype=np.int32)
    zone = np.full(N, -1, dtype=np.int32)
    for k, g in enumerate(material.groups):
        if g not in lattice.sets:
            raise InputError(f"zoned material: no region {g!r} in the lattice (have "
                             f"{sorted(lattice.sets)})")
        idx = lattice.sets[g]
        zone[idx[zone[idx] < 0]] = k
    if np.any(zone < 0):
        raise InputError(f"zoned material: {int(np.count_nonzero(zone < 0))} particles lie in "
                         f"none of the groups {list(material.groups)}")
    if lattice.cells.shape[0]:  # node lattice: a node where materials meet takes the softest
        stiff = np.array([reference_modulus_pa(m) for m in material.materials])
        corner = stiff[zone][lattice.cells]  # (C, 8)
        soft = np.take_along_axis(zone[lattice.cells], np.argmin(corner, axis=1)[:, None], 1)[:, 0]
        has = lattice.pcell >= 0
        cand = np.where(has, soft[np.maximum(lattice.pcell, 0)], zone[:, None])  # (N, 8)
        zone = np.take_along_axis(cand, np.argmin(np.where(has, stiff[cand], np.inf), axis=1)[:, None],
                                  1)[:, 0].astype(np.int32)
    return zone


def reference_modulus_pa(m: ElasticMaterial | DCMaterial) -> float:
    """A zone's stiffness for choosing between zones: E, or a Duncan-Chang E_i at sigma3 = p_a."""
    return m.E_pa if isinstance(m, ElasticMaterial) else m.params.K * m.params.pa_kpa * 1e3


def new_state(lattice: Lattice, material: Material, density_kg_m3: float | np.ndarray,
              settings: EngineSettings = EngineSettings(), active: np.ndarray | None = None) -> State:
    """A state at rest (u = v = 0, no forces) on ``lattice``.

    material: one material, or :class:`dlsm.material.models.Zoned` (one per region).
    density_kg_m3: a number or (N,) per particle; mass of particle i = density_i * V'_i.
    active: (N,) bool, particles placed at the start (default all); bonds to unplaced particles
    wait (staged construction). The alpha_3D of Eq. 13 (1/m) follows EngineSettings.alpha_mode:
    a lone particle's ("bulk") or the lattice's alpha3d ("global"; a rank's part of a
    distributed lattice holds the whole's), so a part's state has the whole's."""
    N = lattice.n_particles
    B = lattice.n_bonds
    rho = np.broadcast_to(np.asarray(density_kg_m3, dtype=float), (N,))
    if not np.all(np.isfinite(rho) & (rho > 0)):
        raise InputError(f"state: density_kg_m3 must be > 0, got {np.min(rho) if rho.size else rho}")
    dc = has_dc(material)
    if settings.form == "total" and dc:
        raise InputError("engine settings: form='total' is for linear elastic materials only "
                         "(Duncan-Chang needs the incremental form)")
    zone = zone_of_particles(lattice, material)
    # 32-bit indices halve the index traffic of the gathers (the hot loops are memory bound)
    idx_t = np.int32 if max(N, 2 * B) < 2**31 - 1 else np.int64
    bi = np.ascontiguousarray(lattice.bond_i, dtype=idx_t)
    bj = np.ascontiguousarray(lattice.bond_j, dtype=idx_t)
    act = np.ones(N, dtype=np.bool_) if active is None else np.asarray(active, dtype=np.bool_).copy()
    bstate = np.where(act[bi] & act[bj], BOND_ACTIVE, BOND_INACTIVE).astype(np.int8)
    alpha = bulk_alpha3d(lattice) if settings.alpha_mode == "bulk" else float(lattice.alpha3d)
    mass = rho * np.asarray(lattice.volume, dtype=float)
    E = np.zeros(N)
    nu = np.zeros(N)
    kn_p = np.zeros(N)
    ks_p = np.zeros(N)
    kv_p = np.zeros(N)
    rows = []
    for k, m in enumerate(zones(material)):
        mine = zone == k
        if isinstance(m, ElasticMaterial):
            E[mine] = m.E_pa
            nu[mine] = m.nu
            kn_p[mine], ks_p[mine], kv_p[mine] = particle_constants(
                m.E_pa, m.nu, alpha, settings.shear_model == "volumetric")
            rows.append(pack_elastic(m.E_pa, m.nu))
        elif isinstance(m, DCMaterial):
            rows.append(pack(m.params, m.settings))  # E, k: from the first DC update below
        else:
            raise InputError(f"state: unknown material {m!r}")
    packed = np.ascontiguousarray(np.stack(rows))
    if settings.shear_model == "paper" and top_nu(material) > NU_PAIR_MAX and (
            settings.fracture or dc):
        sys.stderr.write(f"dlsm: warning: shear_model 'paper' with nu up to {top_nu(material)} > "
                         f"{NU_PAIR_MAX}: negative shear springs (Eq. 20) make the lattice "
                         "unstable under stiffness contrast or with broken bonds\n")
    un_star = np.full(B, np.inf if settings.un_star_m is None else float(settings.un_star_m))
    st = State(
        lattice=lattice, material=material, settings=settings, packed=packed, zone=zone,
        u=np.zeros((N, 3)), v=np.zeros((N, 3)), force=np.zeros((N, 3)), fext=np.zeros((N, 3)),
        mass=mass, m_inert=mass.copy(), volume=np.array(lattice.volume, dtype=float),
        strain=np.zeros((N, 6)), stress=np.zeros((N, 6)), E_t=E, nu_t=nu, kn_p=kn_p, ks_p=ks_p,
        kv_p=kv_p, pvol=np.zeros(N), cell_p=np.zeros(lattice.cells.shape[0]), vscale=np.zeros(N),
        dc_flags=np.zeros(N, dtype=np.int32), active=act, ainv=np.zeros((N, 6)),
        dof_fixed=np.zeros((N, 3), dtype=np.bool_), v_presc=np.zeros((N, 3)),
        # volume and bond_w are the state's own copies: staged placement changes them, never
        # the lattice (which other states may share)
        bond_w=np.array(lattice.bond_weight, dtype=float),
        bforce=np.zeros((B, 4)), bond_state=bstate, un_ref=np.zeros(B),
        un_star=un_star, just_broken=np.zeros(B, dtype=np.uint8),
        nbr_ptr=np.ascontiguousarray(lattice.nbr_ptr, dtype=np.int64),
        nbr_idx=np.ascontiguousarray(lattice.nbr_idx, dtype=idx_t),
        nbr_bond=np.ascontiguousarray(lattice.nbr_bond, dtype=idx_t),
        bond_i=bi, bond_j=bj, alpha3d=alpha,
        surface_stress=np.zeros((N, 6)),
    )
    st.refresh_geometry()
    if dc:
        update_stress_and_tangent(st, dc=True)
    if N >= LARGE_BUILD_PARTICLES:  # the build's temporaries
        release_freed()
    return st
