"""Explicit stepping (Eqs. 11-25): dynamics and the damped quasi-static driver.

One step, with v the half-step velocity that moved the particles to their current u:
  1. local strain rate of every particle from v (least squares, Eqs. 18-19);
  2. bond forces F^t = F^{t-dt} + k v dt (Eqs. 11, 15-20), breakage check if fracture is on;
  3. per particle: force sum (+ external), fabric stress (Eq. 24), DC update (E_t, nu_t ->
     k_n, k_s), v and u update with local damping (Eqs. 21-23).
The total form (linear elastic only) uses u in 1-2 and sets F = k u.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time as _time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numba
import numpy as np

from dlsm import kernels
from dlsm.conditions import Conditions, activate
from dlsm.errors import InputError
from dlsm.state import NU_STABLE_MAX, State
from dlsm.material.models import ElasticMaterial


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
    # one parallel pass, no temporaries: sqrt of the least m/K_i, which is min sqrt(m/K_i)
    # exactly (sqrt is monotonic and correctly rounded)
    return float(np.sqrt(kernels.min_mass_stiffness_ratio(
        st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bond_state, st.kn_p, st.ks_p, st.m_inert,
        st.active, st.dof_fixed, False)))


def set_time_step(st: State) -> float:
    """st.dt = dt_safety * critical_dt (recomputed whenever stiffnesses or masses change)."""
    st.dt = st.settings.dt_safety * critical_dt(st)
    if not np.isfinite(st.dt):
        st.dt = 1.0
    return st.dt


# --------------------------------------------------------------------------------------------
# guards: time step, stability limit of nu, non-finite state
# --------------------------------------------------------------------------------------------
DT_TOLERANCE = 1e-12  # round-off of dt_safety * critical_dt


def moving_critical_dt(st: State) -> float:
    """min sqrt(m_inert / K_i) (s) over placed particles with bonds and at least one free
    (not restrained) component: particles held in every component do not integrate and cannot
    go unstable. >= :func:`critical_dt`, so a step from :func:`set_time_step` always passes."""
    return float(np.sqrt(kernels.min_mass_stiffness_ratio(  # as critical_dt, moving only
        st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bond_state, st.kn_p, st.ks_p, st.m_inert,
        st.active, st.dof_fixed, True)))


def check_time_step(st: State) -> None:
    """Raise FloatingPointError if st.dt exceeds the critical step (the central-difference
    limit 2/omega_max >= its Gershgorin bound sqrt(m/K) per particle, so at dt above that bound
    nothing guarantees stability; with dt_safety <= 1 the engine never sets such a dt itself)."""
    if not (st.dt >= 0 and np.isfinite(st.dt)):
        raise FloatingPointError(f"step {st.steps}: time step dt = {st.dt} s is not a non-negative number")
    crit = moving_critical_dt(st)
    if st.dt > crit * (1.0 + DT_TOLERANCE):
        raise FloatingPointError(
            f"step {st.steps}: time step dt = {st.dt:.6e} s exceeds the critical step "
            f"{crit:.6e} s ({st.dt / crit:.3f} x): above it the explicit scheme is not guaranteed stable; set it with "
            "set_time_step (EngineSettings.dt_safety <= 1)")


def check_material(st: State) -> None:
    """Refuse (InputError) a linear elastic nu above the lattice's measured stability limit
    :data:`dlsm.state.NU_STABLE_MAX`: from nu = 0.45 the 18-neighbour simple-cubic lattice has
    growing modes (negative real eigenvalues of its stiffness) and any run diverges. We refuse
    rather than cap: capping would silently run a different material."""
    m = st.material
    if isinstance(m, ElasticMaterial) and m.nu > NU_STABLE_MAX:
        raise InputError(
            f"elastic material: nu = {m.nu} exceeds the lattice's stability limit "
            f"{NU_STABLE_MAX} (NU_STABLE_MAX, measured: unstable modes from 0.45); use nu <= "
            f"{NU_STABLE_MAX}")


_AXES = "xyz"
_COMPONENTS = {3: "xyz", 6: ("xx", "yy", "zz", "xy", "yz", "xz")}


def check_finite(st: State, where: str) -> None:
    """Raise FloatingPointError naming the step, ``where`` (increment/stage label), the particle
    (or bond) and the quantity of the first non-finite value in the state, if any."""
    per_particle = (("displacement", st.u), ("velocity", st.v), ("force", st.force),
                    ("stress", st.stress), ("external force", st.fext),
                    ("tangent modulus E_t", st.E_t), ("Poisson ratio nu_t", st.nu_t),
                    ("normal spring constant k_n", st.kn_p), ("shear spring constant k_s", st.ks_p),
                    ("inertial mass", st.m_inert))
    for name, a in per_particle:
        ok = np.isfinite(a)
        if ok.all():
            continue
        bad = np.argwhere(~ok)[0]
        i = int(bad[0])
        comp = ""
        if a.ndim == 2:
            comp = f" (component {_COMPONENTS[a.shape[1]][int(bad[1])]})"
        val = a[tuple(bad)]
        raise FloatingPointError(f"step {st.steps}, {where}: {name} of particle {i} is {val}{comp}")
    ok = np.isfinite(st.bforce)
    if not ok.all():
        b, c = (int(x) for x in np.argwhere(~ok)[0])
        name = "normal force" if c == 0 else f"shear force (component {_AXES[c - 1]})"
        raise FloatingPointError(
            f"step {st.steps}, {where}: {name} of the bond between particle {int(st.bond_i[b])} "
            f"and particle {int(st.bond_j[b])} (bond {b}) is {st.bforce[b, c]}")
    if not (np.isfinite(st.dt) and np.isfinite(st.time)):
        raise FloatingPointError(f"step {st.steps}, {where}: time step {st.dt} / time {st.time} not finite")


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
def keep_stable(st: State, mass_scaling: bool, broken: int) -> None:
    """After a chunk of steps: if stiffnesses may have changed (a DC state, or ``broken``
    bonds broke), rescale the masses (quasi-static runs) or recompute the time step, so the
    next steps stay below the critical step."""
    if not (st.is_dc or broken):
        return
    if mass_scaling:
        scale_masses(st)
    else:
        set_time_step(st)


def advance(st: State, n_steps: int, want_stress: bool = True) -> int:
    """Take n_steps explicit steps with dt = st.dt. Returns the number of bonds that broke.

    The stress is recomputed on every DC step and on the last step (if want_stress).
    Refuses (FloatingPointError, one line) a dt above the critical step of the particles that
    move (see :func:`check_time_step`): a step past it grows without bound."""
    if n_steps > 0:
        check_time_step(st)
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
    # the geometry as small codes into a table (bit-identical values, 1/30 of the traffic)
    bcode, btab = st.bond_geometry()
    ccode, ctab = st.entry_geometry()  # live codes: refresh_geometry updates them in place
    for k in range(n_steps):
        kernels.local_strain(st.nbr_ptr, st.nbr_idx, ccode,
                                   ctab, field_, st.ainv, st.strain)
        kernels.surface_stress_update(st.surface_idx, st.surface_normal, st.surface_shear,
                                      st.active, st.kn_p, st.ks_p, st.strain, scale, inc,
                                      st.surface_stress)
        nb = kernels.bond_forces(st.bond_i, st.bond_j, bcode, btab, st.bond_state, field_,
                                       st.strain, st.kn_p, st.ks_p, st.bforce, scale, inc,
                                       s.fracture, st.u, st.un_ref, st.un_star, st.just_broken)
        if nb:
            broken_total += nb
            st.refresh_geometry()
        do_dc = st.is_dc and (st.steps % s.dc_interval == 0)
        do_stress = do_dc or (want_stress and k == n_steps - 1)
        kernels.particle_update(
            st.nbr_ptr, st.nbr_bond, ccode, ctab, st.bforce, st.fext, st.volume,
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
          progress: Progress | None = None, done_before: int = 0, *, where: str = "relaxation",
          start: RelaxResult | None = None, on_chunk=None) -> RelaxResult:
    """Step until the unbalanced-force ratio < tol (checked every check_interval steps) or
    max_steps; non-convergence is returned, the caller reports it. ``done_before``: increments
    finished before this one (for the progress bar). ``where``: the increment/stage label for
    the non-finite guard (:func:`check_finite`, run every check_interval steps). ``start``:
    continue a relaxation that stopped after start.steps steps (checkpoint resume).
    ``on_chunk(result_so_far)`` runs after every chunk that did not converge, at a point where
    the state is complete (masses rescaled): checkpoints and interruptions happen there."""
    ci = st.settings.check_interval
    steps = start.steps if start is not None else 0
    broken = start.broken if start is not None else 0
    ratio = start.ratio if start is not None else np.inf
    while steps < max_steps:
        n = min(ci, max_steps - steps)
        broken += advance(st, n)
        steps += n
        check_finite(st, where)
        ratio = unbalanced_ratio(st)
        if not np.isfinite(ratio):
            raise FloatingPointError(f"step {st.steps}, {where}: unbalanced-force ratio is {ratio} "
                                     f"(dt = {st.dt:.3e} s); check nu (stability) and dt_safety")
        if ratio < tol:
            return RelaxResult(steps, ratio, True, broken)
        keep_stable(st, rescale_masses, broken)
        if progress is not None:  # this increment's share: log of the ratio on its way to tol
            share = min(1.0, max(0.0, np.log(ratio) / np.log(tol))) if 0 < ratio < 1 else 0.0
            progress.update(done_before + share, f"step {st.steps}, ratio {ratio:.1e} (tol {tol:.0e})")
        if on_chunk is not None:
            on_chunk(RelaxResult(steps, ratio, False, broken))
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
    which an increment's displacement controls and load factors go from their old to their new
    values (loads in up to LOAD_RAMP_LEVELS equal stages); mass_scaling: scale inertial masses
    (always reported in the history).

    The ramp is the loading path of the Duncan-Chang run: the tangent follows each particle's
    stress every step, so an increment applied faster than the lattice can spread it (a few
    wave transits, each ~3 steps per particle across with mass scaling) sends a stress front
    from the loaded face that takes the particles behind it along another stress path than
    the homogeneous one, and the relaxation does not undo it (the DC tangent is path
    dependent). Measured on the 16^3 rockfill II cube, 24 shear increments to 15 %: ramp 100
    steps 6.5 % off the material point (tol 1e-4 or 1e-6 alike), 300 steps 2.5 %, 1000 steps
    2.5 % (implicit 3.0 %); the 40 m cube (n = 40) at ramp 100 was 6.4 % off (implicit
    1.26 %). Scenes choose it with :func:`ramp_for`."""

    tol: float = 1e-5
    max_steps: int = 20000
    ramp_steps: int = 100
    mass_scaling: bool = True


# stages of a load ramp (a load factor change applied in this many equal parts)
LOAD_RAMP_LEVELS = 20
# ramp steps per particle across the loaded extent (ramp_for). Measured on the 16^3 cube (see
# QuasiStaticSettings): 19 steps per particle gave q within 2.5 % but eps_vol 2.5e-3 off the
# material point, 62 per particle 7e-4, 190 per particle 3.9e-4 (implicit 4.4e-4); on the
# staged dam (1.5 m, 31 particles high) a 1000-step load ramp moved the peak settlement from
# 1.6 % to 0.2 % below the implicit solver's at no extra steps (the relaxation it replaced).
RAMP_STEPS_PER_PARTICLE = 40


def ramp_for(lattice, axis: int | None = None, minimum: int = 100) -> int:
    """Ramp length (steps) for a lattice: RAMP_STEPS_PER_PARTICLE per particle across its extent
    along ``axis`` (the loading direction; None: the widest extent), at least ``minimum`` (see
    QuasiStaticSettings)."""
    x0 = lattice.x0
    ext = x0.max(axis=0) - x0.min(axis=0)
    across = float(ext[axis] if axis is not None else np.max(ext)) / lattice.spacing + 1.0
    return max(int(minimum), int(np.ceil(RAMP_STEPS_PER_PARTICLE * across)))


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


class _Interrupts:
    """While a checkpointed run is going: SIGINT and SIGTERM only set a flag, acted on at the
    next point where the state is complete (a chunk of relaxation or an increment done), where
    the run writes a checkpoint, says so in one line on stderr and then stops: it calls the
    previous handler if that was a function, as ``prev(signum, None)`` (a frame of None tells
    it the checkpoint is written and reported; Python's default SIGINT handler raises
    KeyboardInterrupt), and otherwise raises KeyboardInterrupt for SIGINT (a second Ctrl-C
    before that point interrupts at once) and SystemExit(128 + 15) for SIGTERM. The previous
    handlers are restored on exit; nothing is installed outside the main thread or when
    disabled."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.pending: int | None = None
        self.prev: dict[int, object] = {}

    def _handler(self, signum, frame) -> None:
        if self.pending == signal.SIGINT and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.pending = signum

    def __enter__(self) -> "_Interrupts":
        if self.enabled:
            for sig in self.SIGNALS:
                prev = signal.getsignal(sig)
                if prev is signal.SIG_IGN:
                    continue
                self.prev[sig] = prev
                signal.signal(sig, self._handler)
        return self

    def restore(self) -> None:
        for sig, prev in self.prev.items():
            signal.signal(sig, prev if prev is not None else signal.SIG_DFL)
        self.prev = {}

    def __exit__(self, *exc) -> None:
        self.restore()

    def stop(self, note: str) -> None:
        """Act on a pending signal (the checkpoint is written): leave the run."""
        signum = self.pending
        if signum is None:
            return
        prev = self.prev.get(signum)
        self.restore()
        name = signal.Signals(signum).name
        sys.stderr.write(f"dlsm: {name} received: {note}\n")
        sys.stderr.flush()
        if callable(prev):
            prev(signum, None)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)


def _run_id(increments: list[Increment], settings: QuasiStaticSettings, sets: list[str]) -> str:
    """A fingerprint of a quasi-static run's inputs: a checkpoint resumes only the run that
    wrote it."""
    import dataclasses
    import json

    incs = [[sorted((k, float(v)) for k, v in i.factors.items()),
             sorted((k, float(v)) for k, v in i.displacements_m.items()), list(i.activate), i.label]
            for i in increments]
    return json.dumps([incs, dataclasses.asdict(settings), sets])


def check_run_arguments(st: State, measure_sets, checkpoint_path, checkpoint_every_steps: int,
                        resume: bool) -> list[str]:
    """Refuse (InputError, one line) a quasi-static run's bad arguments, either driver's:
    an unknown measured set, a negative checkpoint interval, resume without a path. Returns
    the measured sets as a list."""
    sets = list(measure_sets or [])
    for name in sets:
        if name not in st.lattice.sets:
            raise InputError(f"quasi-static: no particle set {name!r} to measure")
    if checkpoint_every_steps < 0:
        raise InputError(f"quasi-static: checkpoint_every_steps must be >= 0, got {checkpoint_every_steps}")
    if resume and checkpoint_path is None:
        raise InputError("quasi-static: resume needs a checkpoint_path")
    return sets


def quasi_static(st: State, cond: Conditions, increments: list[Increment],
                 settings: QuasiStaticSettings = QuasiStaticSettings(),
                 measure_sets: list[str] | None = None, progress: bool = True,
                 checkpoint_path=None, checkpoint_every_steps: int = 0,
                 resume: bool = False) -> History:
    """Run load/displacement increments, each relaxed to equilibrium (damped, Eq. 23).

    Mass scaling, if on, is applied before every increment and whenever stiffnesses change;
    its range is in History.mass_scaling. An increment that hits the step cap is flagged in
    History.converged and warned about on stderr. Every check_interval steps the state is
    checked for NaN/inf (FloatingPointError naming step, increment, particle and quantity).

    checkpoint_path: write a checkpoint (:mod:`dlsm.checkpoint`) after every increment and,
    if checkpoint_every_steps > 0, every that many relaxation steps (at the next multiple of
    check_interval); SIGINT/SIGTERM then write one before the run stops (see _Interrupts).
    resume: continue from the checkpoint at checkpoint_path if there is one (finished
    increments are skipped, an unfinished one continues where it stopped): ``st`` and
    ``cond`` must be built as for the first run; they are overwritten in place and the result
    is bit for bit that of an uninterrupted run. One path per quasi_static call: a checkpoint
    written by a call with other increments or settings is refused (InputError)."""
    if st.settings.chi <= 0.0:
        raise InputError("quasi-static run needs local damping: engine settings chi > 0")
    check_material(st)
    sets = check_run_arguments(st, measure_sets, checkpoint_path, checkpoint_every_steps, resume)
    run_id = _run_id(increments, settings, sets)
    hist = History()
    start_k = 0
    partial = None
    if resume and os.path.exists(checkpoint_path):
        from dlsm import checkpoint as ckp

        ck = ckp.read_for_run(checkpoint_path, run_id)
        ckp.restore_into(st, cond, ck)
        hist, start_k, partial = ck.history, ck.increment_index, ck.partial

    def save(k_done: int, part: dict | None) -> None:
        if checkpoint_path is not None:
            from dlsm.checkpoint import save_checkpoint

            save_checkpoint(checkpoint_path, st, cond, hist, k_done, part, {"run": run_id})

    bar = Progress(len(increments), "dlsm quasi-static", enabled=progress)
    with _Interrupts(checkpoint_path is not None) as intr:
        for k in range(start_k, len(increments)):
            incr = increments[k]
            where = f"increment {k + 1}" + (f" {incr.label!r}" if incr.label else "")
            if partial is not None and partial["increment"] == k:  # resume inside it
                ms = tuple(partial["ms"])
                steps, broken = partial["ramp_steps"], partial["ramp_broken"]
                start = RelaxResult(partial["relax_steps"], partial["ratio"], False,
                                    partial["relax_broken"])
                partial = None
            else:
                ms, steps, broken = _begin_increment(st, cond, incr, k, settings, where)
                start = None

            def part_of(r: RelaxResult, k=k, ms=ms, steps=steps, broken=broken) -> dict:
                return {"increment": k, "ms": [float(x) for x in ms], "ramp_steps": steps,
                        "ramp_broken": broken, "relax_steps": r.steps, "ratio": float(r.ratio),
                        "relax_broken": r.broken}

            if intr.pending is not None:  # interrupted during the ramp: the state is complete
                save(k, part_of(RelaxResult(0, np.inf, False, 0)))
                bar.close()
                intr.stop(f"checkpoint of {where} written to {checkpoint_path}")
            last = [start.steps if start is not None else 0]

            def on_chunk(r: RelaxResult, part_of=part_of, where=where, last=last) -> None:
                due = checkpoint_every_steps > 0 and r.steps - last[0] >= checkpoint_every_steps
                if due or intr.pending is not None:
                    save(k, part_of(r))
                    last[0] = r.steps
                if intr.pending is not None:
                    bar.close()
                    intr.stop(f"checkpoint at step {st.steps} of {where} written to {checkpoint_path}")

            res = relax(st, settings.tol, settings.max_steps - steps, settings.mass_scaling, bar, k,
                        where=where, start=start, on_chunk=on_chunk)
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
            save(k + 1, None)
            if intr.pending is not None:
                bar.close()
                intr.stop(f"checkpoint after {where} written to {checkpoint_path}")
    bar.close()
    return hist


def place_and_check(st: State, cond: Conditions, incr: Increment, k: int) -> None:
    """An increment's placement (staged construction: the named sets become active, the DC
    tangent of the new particles is evaluated) and the check that its loads and displacement
    controls exist; shared by the explicit and implicit drivers."""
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


def _begin_increment(st: State, cond: Conditions, incr: Increment, k: int,
                     settings: QuasiStaticSettings, where: str) -> tuple[tuple, int, int]:
    """An increment's start: placement, mass scaling, load factors, the displacement ramp.
    Returns (mass scaling (min, max), steps taken, bonds broken)."""
    place_and_check(st, cond, incr, k)
    if settings.mass_scaling:
        ms = scale_masses(st)
    else:
        set_time_step(st)
        ms = (1.0, 1.0)
    old = {n: cond.factors[n] for n in incr.factors}
    new = {n: float(f) for n, f in incr.factors.items()}
    loads_move = any(old[n] != new[n] for n in new)
    steps = 0
    broken = 0
    if not (incr.displacements_m or loads_move):
        cond.apply(st)
        return ms, steps, broken
    nr = max(1, settings.ramp_steps)
    # a load change in equal stages, the controlled DOFs at constant velocity, over nr steps;
    # in chunks of check_interval steps, after each of which the step is kept stable as in
    # relax (the controlled DOFs' velocity then re-aimed at their targets: dt may change)
    levels = min(nr, LOAD_RAMP_LEVELS) if loads_move else 1
    ci = st.settings.check_interval
    for j in range(1, levels + 1):
        t = j / levels
        cond.factors.update({n: old[n] + t * (new[n] - old[n]) for n in new})
        cond.apply(st)
        end = (j * nr) // levels
        while steps < end:
            n_c = min(ci, end - steps)
            for name, target in incr.displacements_m.items():
                idx, c = cond.controls[name]
                st.v_presc[idx, c] = (float(target) - st.u[idx, c]) / ((nr - steps) * st.dt)
            b = advance(st, n_c)
            broken += b
            steps += n_c
            check_finite(st, where)
            keep_stable(st, settings.mass_scaling, b)
    cond.factors.update(new)  # exactly the increment's factors (no round-off of the ramp)
    cond.apply(st)
    for name, target in incr.displacements_m.items():
        idx, c = cond.controls[name]
        st.v_presc[idx, c] = 0.0
        st.u[idx, c] = float(target)  # remove the round-off of the ramp
    check_finite(st, where)
    return ms, steps, broken


def dynamic(st: State, cond: Conditions, n_steps: int, every: int = 0,
            callback=None, progress: bool = True, checkpoint_path=None,
            checkpoint_every_steps: int = 0, resume: bool = False) -> None:
    """Undamped (chi as set) dynamics for n_steps with physical masses; the time step is
    re-evaluated every check_interval steps if stiffnesses change. callback(st) runs every
    ``every`` steps.

    checkpoint_path: write a checkpoint (:mod:`dlsm.checkpoint`, history None) at the end and,
    if checkpoint_every_steps > 0, every that many steps (at the next chunk end: chunks are
    check_interval steps, or ``every`` if smaller); SIGINT/SIGTERM then write one at the next
    chunk end and stop (see _Interrupts). resume: continue from the checkpoint at
    checkpoint_path if there is one (``st`` and ``cond`` built as for the first run, restored
    in place), bit for bit the uninterrupted run; the callback runs only for the steps taken
    after the resume. A checkpoint of a call with another n_steps or ``every`` is refused."""
    if checkpoint_every_steps < 0:
        raise InputError(f"dynamic: checkpoint_every_steps must be >= 0, got {checkpoint_every_steps}")
    if resume and checkpoint_path is None:
        raise InputError("dynamic: resume needs a checkpoint_path")
    check_material(st)
    st.m_inert[:] = st.mass
    cond.apply(st)
    if st.dt <= 0:
        set_time_step(st)
    run_id = f"dynamic n_steps={int(n_steps)} every={int(every)}"
    done = 0
    if resume and os.path.exists(checkpoint_path):
        from dlsm import checkpoint as ckp

        ck = ckp.read_checkpoint(checkpoint_path)
        if ck.meta.get("run") != run_id:
            raise InputError(f"{checkpoint_path}: checkpoint written by another run (not a "
                             f"dynamic run of {n_steps} steps, every {every}); remove it or use "
                             "another path")
        ckp.restore_into(st, cond, ck)
        done = int(ck.partial["done"])

    def save() -> None:
        from dlsm.checkpoint import save_checkpoint

        save_checkpoint(checkpoint_path, st, cond, None, int(done >= n_steps),
                        {"done": done}, {"run": run_id})

    bar = Progress(n_steps, "dlsm dynamic", enabled=progress)
    ci = st.settings.check_interval
    chunk = min(ci, every) if every else ci
    last = done
    with _Interrupts(checkpoint_path is not None) as intr:
        while done < n_steps:
            n = min(chunk, n_steps - done)
            broken = advance(st, n - 1, want_stress=False) if n > 1 else 0
            st.extra["v_prev"] = st.v.copy()  # v at t - dt/2, for the energy at t (leapfrog)
            broken += advance(st, 1)
            done += n
            check_finite(st, "dynamic run")
            if st.is_dc or broken:
                set_time_step(st)
            if every and callback is not None and done % every == 0:
                callback(st)
            bar.update(done)
            if checkpoint_path is not None and (
                    done >= n_steps or intr.pending is not None
                    or (checkpoint_every_steps > 0 and done - last >= checkpoint_every_steps)):
                save()
                last = done
            if intr.pending is not None:
                bar.close()
                intr.stop(f"checkpoint at step {st.steps} of the dynamic run written to "
                          f"{checkpoint_path}")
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
    kernels.local_strain(st.nbr_ptr, st.nbr_idx, *st.entry_geometry(),
                         u, st.ainv, strain)
    kernels.bond_forces(st.bond_i, st.bond_j, *st.bond_geometry(), st.bond_state, u, strain, st.kn_p,
                        st.ks_p, bforce, 1.0, False, False, u, st.un_ref, st.un_star,
                        np.zeros_like(st.just_broken))
    kernels.particle_update(
        st.nbr_ptr, st.nbr_bond, *st.entry_geometry(), bforce, np.zeros_like(st.fext),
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
