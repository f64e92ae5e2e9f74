"""Explicit stepping (Eqs. 11-25): dynamics and the damped quasi-static driver.

One step, with v the half-step velocity that moved the particles to their current u:
  1. local strain rate of every particle from v (least squares, Eqs. 18-19);
  2. bond forces F^t = F^{t-dt} + k v dt (Eqs. 11, 15-20), breakage check if fracture is on;
  3. per particle: force sum (+ external), fabric stress (Eq. 24), DC update (E_t, nu_t ->
     k_n, k_s), v and u update with local damping (Eqs. 21-23).
The total form (linear elastic only) uses u in 1-2 and sets F = k u.
"""

from __future__ import annotations

import sys
import time as _time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numba
import numpy as np

from dlsm import kernels
from dlsm.conditions import Conditions, activate
from dlsm.errors import InputError
from dlsm.state import State


# --------------------------------------------------------------------------------------------
class Progress:
    """A one-line progress bar on stderr, shown only once a run has taken ``after_s`` seconds."""

    def __init__(self, total: int, label: str = "dlsm", after_s: float = 3.0, enabled: bool = True):
        self.total = max(1, int(total))
        self.label = label
        self.t0 = _time.perf_counter()
        self.after_s = after_s
        self.enabled = enabled and sys.stderr is not None
        self.shown = False
        self._last = 0.0

    def update(self, done: float, note: str = "") -> None:
        """``done`` out of ``total`` units (may be fractional)."""
        if not self.enabled:
            return
        now = _time.perf_counter()
        if now - self.t0 < self.after_s or now - self._last < 0.5:
            return
        self._last = now
        self.shown = True
        frac = min(1.0, done / self.total)
        bar = "#" * int(30 * frac)
        elapsed = now - self.t0
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}% {elapsed:6.0f} s {note}   ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()


# --------------------------------------------------------------------------------------------
def particle_stiffness(st: State) -> np.ndarray:
    """(N,) sum over each particle's active bonds of k_n + |k_s| (N/m)."""
    out = np.zeros(st.n_particles)
    kernels.particle_stiffness(st.nbr_ptr, st.nbr_bond, st.bond_state, st.bond_i, st.bond_j,
                               st.kn_p, st.ks_p, out)
    return out


def critical_dt(st: State) -> float:
    """min over placed particles with bonds of sqrt(m_inert / K_i) (s); the step is
    dt_safety times this (a Gershgorin bound of the largest eigenfrequency; verified by the
    undamped energy test)."""
    K = particle_stiffness(st)
    ok = st.active & (K > 0)
    if not np.any(ok):
        return np.inf
    return float(np.min(np.sqrt(st.m_inert[ok] / K[ok])))


def set_time_step(st: State) -> float:
    """st.dt = dt_safety * critical_dt (recomputed whenever stiffnesses or masses change)."""
    st.dt = st.settings.dt_safety * critical_dt(st)
    if not np.isfinite(st.dt):
        st.dt = 1.0
    return st.dt


def scale_masses(st: State) -> tuple[float, float]:
    """Mass scaling for quasi-static runs: m_inert_i = K_i (kg, with K_i in N/m) so that every
    particle has the same critical step (1 s of fictitious time); the static solution does not
    depend on the masses. Returns (min, max) of m_inert / m over particles with bonds."""
    K = particle_stiffness(st)
    ok = K > 0
    st.m_inert[:] = st.mass
    st.m_inert[ok] = K[ok]
    ratio = st.m_inert[ok] / st.mass[ok]
    set_time_step(st)
    if ratio.size == 0:
        return 1.0, 1.0
    st.mass_scaling = float(np.max(ratio))
    return float(np.min(ratio)), float(np.max(ratio))


# --------------------------------------------------------------------------------------------
def advance(st: State, n_steps: int, want_stress: bool = True) -> int:
    """Take n_steps explicit steps with dt = st.dt. Returns the number of bonds that broke.

    The stress is recomputed on every DC step and on the last step (if want_stress)."""
    s = st.settings
    inc = s.form == "incremental"
    field_ = st.v if inc else st.u
    scale = st.dt if inc else 1.0
    alpha = float(st.alpha3d)
    bgeo = st.bgeo
    with threads_for(st):
        return _steps(st, n_steps, want_stress, inc, field_, scale, alpha, bgeo)


@contextmanager
def threads_for(st: State):
    """One numba thread for lattices below EngineSettings.parallel_min_particles (results are
    identical for any thread count), the caller's setting otherwise; restored on exit."""
    threads = numba.get_num_threads()
    if st.n_particles < st.settings.parallel_min_particles:
        numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(threads)


def _steps(st: State, n_steps: int, want_stress: bool, inc: bool, field_, scale: float,
           alpha: float, bgeo) -> int:
    s = st.settings
    broken_total = 0
    for k in range(n_steps):
        kernels.local_strain(st.nbr_ptr, st.nbr_idx, st.cgeo, field_, st.ainv, st.strain)
        kernels.surface_stress_update(st.surface_idx, st.surface_normal, st.surface_shear,
                                      st.active, st.kn_p, st.ks_p, st.strain, scale, inc,
                                      st.surface_stress)
        nb = kernels.bond_forces(st.bond_i, st.bond_j, bgeo, st.bond_state, field_, st.strain,
                                 st.kn_p, st.ks_p, st.bforce, scale, inc, s.fracture, st.u,
                                 st.un_ref, st.un_star, st.just_broken)
        if nb:
            broken_total += nb
            st.refresh_geometry()
        do_dc = st.is_dc and (st.steps % s.dc_interval == 0)
        do_stress = do_dc or (want_stress and k == n_steps - 1)
        kernels.particle_update(
            st.nbr_ptr, st.nbr_bond, st.cgeo, st.bforce, st.fext, st.volume,
            st.active, st.dof_fixed, st.v_presc, st.m_inert, s.chi, st.dt, st.v, st.u, st.force,
            st.stress, st.surface_stress, do_stress, do_dc, True, st.packed, alpha, st.E_t, st.nu_t, st.kn_p,
            st.ks_p, st.dc_flags)
        st.steps += 1
        st.time += st.dt
    return broken_total


def unbalanced_ratio(st: State) -> float:
    """See :func:`dlsm.kernels.unbalanced_ratio` (0 at static equilibrium)."""
    return float(kernels.unbalanced_ratio(st.nbr_ptr, st.nbr_bond, st.bforce, st.fext,
                                          st.force, st.dof_fixed, st.active))


def kinetic_energy(st: State) -> float:
    return float(kernels.kinetic_energy(st.m_inert, st.v))


def total_energy(st: State) -> float:
    """Kinetic + stored energy (J) at the time of the last force evaluation: the kinetic part
    uses the mean of the half-step velocities around it (leapfrog), which :func:`dynamic`
    keeps in st.extra["v_prev"]."""
    v_prev = st.extra.get("v_prev", st.v)
    vm = 0.5 * (v_prev + st.v)
    return float(kernels.kinetic_energy(st.m_inert, vm)) + stored_energy(st)


def stored_energy(st: State) -> float:
    """Bond energy sum F_n^2/(2k_n) + |F_s|^2/(2k_s) (J), for constant stiffnesses."""
    return float(kernels.bond_energy(st.bond_i, st.bond_j, st.bond_state, st.kn_p, st.ks_p,
                                     st.bforce))


# --------------------------------------------------------------------------------------------
@dataclass
class RelaxResult:
    steps: int
    ratio: float
    converged: bool
    broken: int


def relax(st: State, tol: float, max_steps: int, rescale_masses: bool,
          progress: Progress | None = None, done_before: int = 0) -> RelaxResult:
    """Step until the unbalanced-force ratio < tol (checked every check_interval steps) or
    max_steps; non-convergence is returned, the caller reports it. ``done_before``: increments
    finished before this one (for the progress bar)."""
    ci = st.settings.check_interval
    steps = 0
    broken = 0
    ratio = np.inf
    while steps < max_steps:
        n = min(ci, max_steps - steps)
        broken += advance(st, n)
        steps += n
        ratio = unbalanced_ratio(st)
        if not np.isfinite(ratio) or not np.all(np.isfinite(st.u)):
            raise FloatingPointError(f"explicit solver diverged after {st.steps} steps "
                                     f"(dt = {st.dt:.3e} s); check nu (stability) and dt_safety")
        if ratio < tol:
            return RelaxResult(steps, ratio, True, broken)
        if st.is_dc or broken:  # stiffnesses changed: keep the step stable
            if rescale_masses:
                scale_masses(st)
            else:
                set_time_step(st)
        if progress is not None:  # this increment's share: log of the ratio on its way to tol
            share = min(1.0, max(0.0, np.log(ratio) / np.log(tol))) if 0 < ratio < 1 else 0.0
            progress.update(done_before + share, f"step {st.steps}, ratio {ratio:.1e} (tol {tol:.0e})")
    return RelaxResult(steps, ratio, False, broken)


@dataclass
class Increment:
    """One quasi-static increment.

    factors: load name -> load factor at the end of this increment (loads not named keep
        their factor); displacements_m: control name -> target displacement (m) at the end;
    activate: particle sets placed at the start (staged construction); label: for histories.
    """

    factors: dict[str, float] = field(default_factory=dict)
    displacements_m: dict[str, float] = field(default_factory=dict)
    activate: list[str] = field(default_factory=list)
    label: str = ""


@dataclass(frozen=True)
class QuasiStaticSettings:
    """tol: unbalanced-force ratio that ends an increment's relaxation; max_steps: step cap per
    increment (hitting it is recorded and warned about, never silent); ramp_steps: steps over
    which a displacement increment is applied; mass_scaling: scale inertial masses (always
    reported in the history)."""

    tol: float = 1e-5
    max_steps: int = 20000
    ramp_steps: int = 100
    mass_scaling: bool = True


@dataclass
class History:
    """Per increment: label, steps, ratio, converged, load factors, and for every measured set
    the mean displacement (m, 3) and the sum of support reactions -(net force) (N, 3) and of
    applied external forces (N, 3)."""

    label: list[str] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    ratio: list[float] = field(default_factory=list)
    converged: list[bool] = field(default_factory=list)
    factors: list[dict] = field(default_factory=list)
    broken: list[int] = field(default_factory=list)
    mean_u: dict[str, list] = field(default_factory=dict)
    reaction: dict[str, list] = field(default_factory=dict)
    applied: dict[str, list] = field(default_factory=dict)
    mass_scaling: list[tuple[float, float]] = field(default_factory=list)
    dt: list[float] = field(default_factory=list)

    def arrays(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(mean displacement (n_inc, 3), reaction (n_inc, 3)) of a measured set."""
        return np.array(self.mean_u[name]), np.array(self.reaction[name])

    def to_dict(self) -> dict:
        return {
            "label": self.label, "steps": self.steps, "ratio": self.ratio,
            "converged": self.converged, "factors": self.factors, "broken": self.broken,
            "mean_u_m": {k: np.asarray(v).tolist() for k, v in self.mean_u.items()},
            "reaction_n": {k: np.asarray(v).tolist() for k, v in self.reaction.items()},
            "applied_n": {k: np.asarray(v).tolist() for k, v in self.applied.items()},
            "mass_scaling_min_max": self.mass_scaling, "dt_s": self.dt,
        }


def record(st: State, hist: History, sets: list[str]) -> None:
    for name in sets:
        idx = st.lattice.sets[name]
        hist.mean_u.setdefault(name, []).append(st.u[idx].mean(axis=0))
        hist.reaction.setdefault(name, []).append(-st.force[idx].sum(axis=0))
        hist.applied.setdefault(name, []).append(st.fext[idx].sum(axis=0))


def quasi_static(st: State, cond: Conditions, increments: list[Increment],
                 settings: QuasiStaticSettings = QuasiStaticSettings(),
                 measure_sets: list[str] | None = None, progress: bool = True) -> History:
    """Run load/displacement increments, each relaxed to equilibrium (damped, Eq. 23).

    Mass scaling, if on, is applied before every increment and whenever stiffnesses change;
    its range is in History.mass_scaling. An increment that hits the step cap is flagged in
    History.converged and warned about on stderr."""
    if st.settings.chi <= 0.0:
        raise InputError("quasi-static run needs local damping: engine settings chi > 0")
    sets = list(measure_sets or [])
    for name in sets:
        if name not in st.lattice.sets:
            raise InputError(f"quasi-static: no particle set {name!r} to measure")
    hist = History()
    bar = Progress(len(increments), "dlsm quasi-static", enabled=progress)
    for k, incr in enumerate(increments):
        for s in incr.activate:
            activate(st, cond.set(s))
        if incr.activate and st.is_dc:
            from dlsm.state import update_dc
            update_dc(st)
        for name in incr.factors:
            if name not in cond.loads:
                raise InputError(f"increment {k}: no load named {name!r} (have {sorted(cond.loads)})")
        for name in incr.displacements_m:
            if name not in cond.controls:
                raise InputError(f"increment {k}: no displacement control {name!r}")
        if settings.mass_scaling:
            ms = scale_masses(st)
        else:
            set_time_step(st)
            ms = (1.0, 1.0)
        cond.factors.update({n: float(f) for n, f in incr.factors.items()})
        cond.apply(st)
        steps = 0
        broken = 0
        if incr.displacements_m:  # ramp the controlled DOFs to their targets
            nr = max(1, settings.ramp_steps)
            for name, target in incr.displacements_m.items():
                idx, c = cond.controls[name]
                st.v_presc[idx, c] = (float(target) - st.u[idx, c]) / (nr * st.dt)
            broken += advance(st, nr)
            steps += nr
            for name, target in incr.displacements_m.items():
                idx, c = cond.controls[name]
                st.v_presc[idx, c] = 0.0
                st.u[idx, c] = float(target)  # remove the round-off of the ramp
        res = relax(st, settings.tol, settings.max_steps - steps, settings.mass_scaling, bar, k)
        steps += res.steps
        broken += res.broken
        hist.label.append(incr.label or f"increment {k + 1}")
        hist.steps.append(steps)
        hist.ratio.append(res.ratio)
        hist.converged.append(res.converged)
        hist.factors.append(dict(cond.factors))
        hist.broken.append(broken)
        hist.mass_scaling.append(ms)
        hist.dt.append(st.dt)
        record(st, hist, sets)
        if not res.converged:
            bar.close()
            sys.stderr.write(f"dlsm: warning: {hist.label[-1]} stopped at the step cap "
                             f"({steps} steps) with unbalanced-force ratio {res.ratio:.2e} "
                             f"> tol {settings.tol:.1e}\n")
    bar.close()
    return hist


def dynamic(st: State, cond: Conditions, n_steps: int, every: int = 0,
            callback=None, progress: bool = True) -> None:
    """Undamped (chi as set) dynamics for n_steps with physical masses; the time step is
    re-evaluated every check_interval steps if stiffnesses change. callback(st) runs every
    ``every`` steps."""
    st.m_inert[:] = st.mass
    cond.apply(st)
    if st.dt <= 0:
        set_time_step(st)
    bar = Progress(n_steps, "dlsm dynamic", enabled=progress)
    done = 0
    ci = st.settings.check_interval
    chunk = min(ci, every) if every else ci
    while done < n_steps:
        n = min(chunk, n_steps - done)
        broken = advance(st, n - 1, want_stress=False) if n > 1 else 0
        st.extra["v_prev"] = st.v.copy()  # v at t - dt/2, for the energy at t (leapfrog)
        broken += advance(st, 1)
        done += n
        if st.is_dc or broken:
            set_time_step(st)
        if every and callback is not None and done % every == 0:
            callback(st)
        bar.update(done)
    bar.close()


def internal_force(st: State, u: np.ndarray) -> np.ndarray:
    """(N,3) bond force sum (N) for a displacement field u (m) in the total form with the
    state's current stiffnesses: the linear operator F_int(u) = -K u of the elastic lattice.
    Leaves the state untouched (works on copies)."""
    lat = st.lattice
    strain = np.zeros_like(st.strain)
    bforce = np.zeros_like(st.bforce)
    force = np.zeros_like(st.force)
    stress = np.zeros_like(st.stress)
    u = np.ascontiguousarray(u, dtype=float)
    kernels.local_strain(st.nbr_ptr, st.nbr_idx, st.cgeo, u, st.ainv, strain)
    kernels.bond_forces(st.bond_i, st.bond_j, st.bgeo, st.bond_state, u, strain, st.kn_p,
                        st.ks_p, bforce, 1.0, False, False, u, st.un_ref, st.un_star,
                        np.zeros_like(st.just_broken))
    kernels.particle_update(
        st.nbr_ptr, st.nbr_bond, st.cgeo, bforce, np.zeros_like(st.fext),
        st.volume, st.active, st.dof_fixed, st.v_presc, st.m_inert, 0.0, 0.0, st.v, st.u, force,
        stress, np.zeros_like(st.stress), False, False, False, st.packed, float(st.alpha3d), st.E_t, st.nu_t, st.kn_p,
        st.ks_p, st.dc_flags)
    return force


def stiffness_matrix(st: State) -> np.ndarray:
    """Dense (3N, 3N) linearised stiffness K = -dF_int/du (N/m) by probing unit displacements:
    small lattices only (stability analysis). Not symmetric (the shear term, SPEC.md)."""
    N = st.n_particles
    K = np.zeros((3 * N, 3 * N))
    e = np.zeros((N, 3))
    with threads_for(st):
        for k in range(3 * N):
            e.flat[k] = 1.0
            K[:, k] = -internal_force(st, e).ravel()
            e.flat[k] = 0.0
    return K
