"""The implicit quasi-static driver: tangent solves to equilibrium per increment (Heun's
trapezoidal scheme for Duncan-Chang), event-driven breakage with sub-increment halving,
staged placement, checkpoints; the implicit twin of :func:`dlsm.solvers.explicit.quasi_static`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from dlsm import operations as ops
from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN
from dlsm.errors import InputError
from dlsm.kernels import step
from dlsm.memory import assign
from dlsm.solvers.explicit import check_finite
from dlsm.solvers.implicit.assembly import solver_fixed
from dlsm.solvers.implicit.linear_system import LinearSystem
from dlsm.solvers.run import (History, Increment, Interrupts, Progress, RunCheckpoint,
                              check_run_arguments, place_and_check, run_id)


def linear_system_for(st, sticky: bool = False) -> LinearSystem:
    """The linear system for a state: :class:`LinearSystem` in one process, its distributed twin
    (dlsm.solvers.implicit.distributed_system) on a distributed layout."""
    if st.layout.owned is None:
        return LinearSystem(sticky=sticky)
    from dlsm.solvers.implicit.distributed_system import DistributedSystem

    return DistributedSystem(sticky=sticky)


@dataclass
class ImplicitStep:
    """One equilibrium solve: unknowns, Krylov iterations, unbalanced-force ratio after it."""

    dofs: int
    iterations: int
    ratio: float


def equilibrium_step(st, du_prescribed: np.ndarray | None = None, rtol: float = 1e-9,
                     system: LinearSystem | None = None,
                     stats: ImplicitStats | None = None,
                     guess: np.ndarray | None = None) -> ImplicitStep:
    """Bring a state to equilibrium with one tangent solve, the implicit twin of relaxing it.

    Solves K du = r, r the unbalanced force (external plus bond forces, N) on the free dofs of the
    placed particles, with du = ``du_prescribed`` (N, 3) on restrained dofs (zero if None).
    Then updates exactly as the explicit engine does, with the field du in place of v dt:
    bond forces F += k du (Eqs. 11, 17, current tangent stiffnesses), fabric stress (Eq. 24),
    and, for Duncan-Chang, E_t, nu_t, k_n, k_s per particle. For a linear-elastic state starting
    from rest one step is the exact static answer; for Duncan-Chang, repeating it is an
    equilibrium iteration with the tangent stiffness. ``system``: reuse its pattern and
    preconditioner set-up (one is made and closed here if None); ``stats``: timings added;
    ``guess``: (N, 3) an estimate of du (its free dofs start GMRES; e.g. the trapezoidal
    predictor's du for the corrector).
    """
    t0 = time.perf_counter()
    own = system is None
    if own:
        system = linear_system_for(st)
    try:
        fixed = solver_fixed(st)
        system.assemble(st, fixed)
        du = np.zeros((st.n_particles, 3))
        if du_prescribed is not None:
            du[fixed] = np.asarray(du_prescribed, float)[fixed]
        du[~st.active] = 0.0
        _forces_at_rest(st, dc=False)
        r = st.force.copy()
        if np.any(du):  # move K_fc du_c to the right-hand side (K du = -F_int(du))
            r += ops.internal_force(st, du)
        r[fixed] = 0.0
        t1 = time.perf_counter()
        x0 = None
        if guess is not None:
            x0 = np.where(fixed, 0.0, guess).reshape(-1)
        x, its = system.solve(st, r.reshape(-1), rtol, x0)
        t2 = time.perf_counter()
        refuse_indefinite(st, fixed, x, r.reshape(-1))
        np.copyto(du, x.reshape(-1, 3), where=~fixed)
        del x, r  # before the bond update (the run's peak memory)
    finally:
        if own:
            system.close()
    ops.add_increment(st, du)
    _forces_at_rest(st, dc=st.is_dc)
    mine = ~fixed if st.layout.owned is None else ~fixed[st.layout.owned]
    step = ImplicitStep(dofs=int(st.layout.sum(float(np.count_nonzero(mine)))), iterations=its,
                        ratio=ops.unbalanced_ratio(st))
    if stats is not None:
        stats.assembly_s += t1 - t0
        stats.solve_s += t2 - t1
        stats.update_s += time.perf_counter() - t2
        stats.solves += 1
        stats.iterations += its
        stats.dofs = max(stats.dofs, step.dofs)
    return step


# lattices up to this many unknowns get the eigenvalue probe of refuse_indefinite (a sparse LU
# of the two-hop K and a few shift-invert Arnoldi steps: well under a second there)
EIGEN_PROBE_MAX_DOFS = 20000


def refuse_indefinite(st, fixed: np.ndarray, x: np.ndarray, r: np.ndarray) -> None:
    """Refuse (FloatingPointError, one line) the solve of an indefinite tangent: GMRES and LU
    solve such a system as readily as a stable one, and the "converged" equilibrium is then a
    saddle the lattice would never rest at. Only the paper's lattice (shear_model "paper") with
    a negative shear spring (nu > 1/4, Eq. 20) can be indefinite; there: up to
    EIGEN_PROBE_MAX_DOFS unknowns the eigenvalues of K nearest zero must have positive real
    parts, and on any size the solve's curvature du . K du = du . r must be positive."""
    lay = st.layout
    if st.settings.shear_model != "paper" or not lay.max(float(np.any(st.ks_p[st.active] < 0.0))):
        return
    if lay.owned is None:
        curvature = float(np.dot(x, r))
    else:  # the owned dofs' share, summed over the ranks
        dofs = np.repeat(lay.owned, 3)
        curvature = float(lay.sum(float(np.dot(x[dofs], r[dofs]))))
    lowest = None
    n_free = int(np.count_nonzero(~fixed))
    if n_free <= EIGEN_PROBE_MAX_DOFS and lay.owned is None:
        import scipy.sparse.linalg as spla

        from dlsm.solvers.implicit.assembly import stiffness_matrix

        K = stiffness_matrix(st, fixed).tocsc()
        lam = spla.eigs(K, k=min(6, K.shape[0] - 2), sigma=0.0, return_eigenvectors=False)
        lowest = float(np.min(lam.real))
    if curvature < 0.0 or (lowest is not None and lowest < 0.0):
        what = (f"an eigenvalue with real part {lowest:.3e} N/m" if lowest is not None and lowest < 0
                else f"negative curvature du.K.du = {curvature:.3e}")
        raise FloatingPointError(
            f"implicit solver: the tangent stiffness is indefinite ({what}): the paper's lattice "
            "with negative shear springs (nu > 0.25, Eq. 20) is unstable here, and its solution "
            "is refused; use EngineSettings(shear_model='volumetric')")


def _forces_at_rest(st, dc: bool) -> None:
    """force = f_ext + bond forces, fabric stress and (``dc``) the DC update; no motion (an
    implicit state carries no velocity)."""
    assign(st.v, 0.0)
    ops.update_stress_and_tangent(st, dc)


@dataclass
class ImplicitStats:
    """Where an implicit run's time went (filled by :func:`quasi_static` when passed):
    assembly_s (patterns and values), solve_s (linear solves incl. AMG set-up), update_s (force,
    stress and DC updates after each solve), seconds; solves, Krylov iterations (sum), two-hop
    patterns built, PETSc preconditioners set up from scratch, the largest unknown count.

    Fracture (event-driven breakage, see :func:`quasi_static`): break_events (times the most
    overloaded bond(s) were broken, those of sub-increments taken again after a halving
    included), bonds_broken (kept ones only), break_solves (equilibrium solves at fixed load
    after an event, likewise all), halvings (sub-increments halved because a cascade did not settle
    within ImplicitSettings.max_events), uncapped (cascades let run to the end at the smallest
    sub-increment); per increment: events_per_increment, halvings_per_increment."""

    assembly_s: float = 0.0
    solve_s: float = 0.0
    update_s: float = 0.0
    solves: int = 0
    iterations: int = 0
    patterns: int = 0
    preconditioners: int = 0
    dofs: int = 0
    break_events: int = 0
    bonds_broken: int = 0
    break_solves: int = 0
    halvings: int = 0
    uncapped: int = 0
    events_per_increment: list = field(default_factory=list)
    halvings_per_increment: list = field(default_factory=list)


@dataclass(frozen=True)
class ImplicitSettings:
    """tol: unbalanced-force ratio that ends an increment's equilibrium iterations (the explicit
    driver's criterion); max_iterations: tangent solves per equilibrium (hitting it is recorded
    and warned about, never silent); rtol: Krylov tolerance of each solve (100 times below the
    default tol: one solve per increment meets tol, and the unbalanced-force check, not rtol,
    decides); predictor_rtol: that of the trapezoidal predictor's solve (it only reads the
    tangent at the predicted end: an error e in its du moves that tangent by O(e); the measured
    choice: docs/measurements.md, implicit solver). The corrector's GMRES starts from the
    predictor's du.

    scheme (Duncan-Chang only; a linear-elastic increment is one exact solve): "euler" takes
    each increment with the tangent at its start (first order in the increment); "trapezoidal"
    solves it once so (predictor), then again from the start with the mean of the start and
    predicted tangents k_n, k_s (Heun; second order, two solves). Both end in equilibrium of the
    bond forces they accumulate (F += k du is linear in du), as the explicit driver's do.

    Fracture (states with EngineSettings.fracture; see :func:`quasi_static`):
    max_events: breakage events per (sub-)increment before the cascade counts as not settling
    and the sub-increment is halved; max_halvings: halvings per increment, after which the
    cascade at the smallest sub-increment runs until no bond is over u_n* (an unstable crack
    under displacement control: no smaller step avoids it); break_band: 0 breaks the single
    most overloaded bond per event (the reference); b > 0 breaks, per event, every bond over
    u_n* whose overload u_n/u_n* is within the fraction b of the largest (batching ties, e.g.
    a uniform section; b = 1e-9 batches round-off ties only)."""

    tol: float = 1e-5
    max_iterations: int = 30
    rtol: float = 1e-7
    predictor_rtol: float = 1e-4
    scheme: str = "trapezoidal"
    max_events: int = 100
    max_halvings: int = 4
    break_band: float = 0.0

    def __post_init__(self) -> None:
        if self.scheme not in ("euler", "trapezoidal"):
            raise InputError(f"implicit settings: scheme must be 'euler' or 'trapezoidal', got {self.scheme!r}")
        if self.max_events < 1 or self.max_halvings < 0:
            raise InputError(f"implicit settings: max_events must be >= 1 and max_halvings >= 0, "
                             f"got {self.max_events}, {self.max_halvings}")
        if not (0.0 <= self.break_band < 1.0):
            raise InputError(f"implicit settings: break_band must lie in [0, 1), got {self.break_band}")


_INCREMENT_FIELDS = ("u", "bforce", "stress", "surface_stress", "force", "E_t", "nu_t", "kn_p",
                     "ks_p", "kv_p", "pvol", "cell_p", "vscale", "dc_flags")
# what a breakage event changes besides an increment's fields (restored when a sub-increment
# is halved; the geometry derived from bond_state then by refresh_geometry)
_FRACTURE_FIELDS = _INCREMENT_FIELDS + ("bond_state", "just_broken")
# Forces below this fraction of the largest force sum the run has carried are round-off of the
# incremental updates (F += k du accumulates ~1e-16 of the largest force ever carried): once a
# specimen has parted, its unbalance is measured against this floor, not against its own
# vanishing forces.
FORCE_FLOOR = 1e-6


def _trapezoidal_predictor(st, du0: np.ndarray, rtol: float, system: LinearSystem,
                           stats: ImplicitStats | None) -> np.ndarray:
    """Heun's predictor for a DC increment: solve with the start tangent, read the tangent
    at the predicted end, restore the start and leave k_n, k_s at the mean of the two (the
    caller's solve then takes the increment with it; K_v likewise). Returns the predicted du (N, 3), the
    corrector's initial guess."""
    saved = {name: getattr(st, name).copy() for name in _INCREMENT_FIELDS}
    equilibrium_step(st, du0, rtol, system, stats)
    du_pred = st.u - saved["u"]
    kn1, ks1, kv1 = st.kn_p.copy(), st.ks_p.copy(), st.kv_p.copy()
    for name, val in saved.items():
        getattr(st, name)[...] = val
    st.kn_p[:] = 0.5 * (saved["kn_p"] + kn1)
    st.ks_p[:] = 0.5 * (saved["ks_p"] + ks1)
    st.kv_p[:] = 0.5 * (saved["kv_p"] + kv1)
    return du_pred


def force_sum(st) -> float:
    """The denominator of the unbalanced-force ratio (:func:`dlsm.operations.unbalanced_sums`),
    N: over the placed particles, |f_ext|_1 plus |F_n| + |F_s|_1 of each of their bonds (plus
    the volumetric force terms' scale)."""
    return ops.unbalanced_sums(st)[1]


def bond_normal_deformation(st) -> np.ndarray:
    """(B,) u_n = n . (u_j - u_i) - un_ref (m, elongation positive): the breakage measure of
    :func:`dlsm.kernels.step.bond_forces` (Eq. 14, small-strain form, counted from placement)."""
    out = np.empty(st.n_bonds)
    step.normal_deformations(st.bond_i, st.bond_j, *st.bond_geometry(), st.u, st.un_ref, out)
    return out


def overloaded_bonds(st) -> tuple[np.ndarray, np.ndarray]:
    """(indices, u_n / u_n*) of the active bonds at or over their ultimate normal deformation
    (u_n >= u_n*: the spring no longer holds, Eq. 11)."""
    un = bond_normal_deformation(st)
    idx = np.nonzero((st.bond_state == BOND_ACTIVE) & (un >= st.un_star))[0]
    return idx, un[idx] / st.un_star[idx]


def break_bonds(st, idx: np.ndarray) -> None:
    """Break bonds ``idx`` for good (Eq. 11): normal and shear spring together, forces zero,
    state BOND_BROKEN, the particles' geometry refreshed and their volumetric stress released
    (:func:`dlsm.operations.release_broken`): what the explicit step does on breakage."""
    st.bond_state[idx] = BOND_BROKEN
    st.just_broken[idx] = 1
    st.bforce[idx] = 0.0
    ops.release_broken(st)


@dataclass
class _Run:
    """What the driver carries between equilibria: the settings, the linear system, the
    stats and the largest force sum seen (FORCE_FLOOR)."""

    settings: ImplicitSettings
    system: LinearSystem
    stats: ImplicitStats | None
    force_max: float = 0.0

    def converged(self, st, ratio: float) -> bool:
        if ratio < self.settings.tol:
            return True
        den = force_sum(st)
        self.force_max = max(self.force_max, den)
        floor = FORCE_FLOOR * self.force_max
        return bool(den < floor and ratio * den < self.settings.tol * floor)


def _equilibrate(st, run: _Run, du0: np.ndarray | None, predict: bool) -> tuple[int, float, bool]:
    """Tangent solves at the current loads until the unbalanced-force ratio is below tol (or
    max_iterations); the first takes the prescribed increment ``du0`` (None: none), with
    Heun's predictor first if ``predict`` and the state is DC with the trapezoidal scheme.
    Returns (solves, ratio, converged)."""
    s = run.settings
    solves = 0
    guess = None
    if predict and st.is_dc and s.scheme == "trapezoidal":
        guess = _trapezoidal_predictor(st, du0, max(s.rtol, s.predictor_rtol), run.system,
                                       run.stats)
        solves += 1
    first, ratio, ok = True, np.inf, False
    while solves < s.max_iterations:
        res = equilibrium_step(st, du0 if first else None, s.rtol, run.system, run.stats,
                               guess if first else None)
        first = False
        solves += 1
        ratio = res.ratio
        if not np.isfinite(ratio):
            raise FloatingPointError(f"implicit solver: non-finite unbalanced-force ratio {ratio}")
        run.force_max = max(run.force_max, force_sum(st))
        ok = run.converged(st, ratio)
        if ok:
            break
    return solves, ratio, ok


def _cascade(st, run: _Run, cap: int | None) -> tuple[bool, int, int, int, float, bool]:
    """Event-driven breakage at fixed load: while some bond is over u_n*, break the most
    overloaded one (or the band of ImplicitSettings.break_band) and re-solve to equilibrium.
    Stops unsettled after ``cap`` events (None: no cap). Returns (settled, events, bonds
    broken, solves, last ratio, all equilibria converged); ratio is nan if no event."""
    band = run.settings.break_band
    events = broken = solves = 0
    ratio, ok = float("nan"), True
    while True:
        idx, over = overloaded_bonds(st)
        sel, chosen = st.layout.choose_bonds(st, idx, over, band)  # over all ranks
        if chosen == 0:
            return True, events, broken, solves, ratio, ok
        if cap is not None and events >= cap:
            return False, events, broken, solves, ratio, ok
        break_bonds(st, sel)
        events += 1
        broken += chosen
        n, ratio, conv = _equilibrate(st, run, None, predict=False)
        solves += n
        ok = ok and conv


@dataclass
class _Tally:
    """What an increment's sub-increments add up to."""

    solves: int = 0
    broken: int = 0
    events: int = 0
    halvings: int = 0
    ratio: float = np.inf
    converged: bool = True


def _sub_increment(st, cond, incr: Increment, f0: dict, controls: dict, s1: float, depth: int,
                   run: _Run, t: _Tally) -> bool:
    """Take the increment from where it stands to the fraction ``s1`` of it (load factors and
    control targets linearly interpolated): equilibrium, then (fracture) the breakage cascade.
    Returns False, with the state back at the sub-increment's start, if the cascade did not
    settle within max_events (the caller halves the step); the solves spent stay counted."""
    s = run.settings
    fracture = bool(st.settings.fracture)
    saved = None
    if fracture:
        saved = ({n: getattr(st, n).copy() for n in _FRACTURE_FIELDS}, dict(cond.factors),
                 (t.broken, t.events, t.ratio, t.converged))
    for n, f in incr.factors.items():
        cond.factors[n] = f0[n] + s1 * (float(f) - f0[n])
    cond.apply(st)
    du0 = np.zeros_like(st.u)
    for idx, c, ua, ub in controls.values():
        du0[idx, c] = (ua + s1 * (ub - ua)) - st.u[idx, c]
    n, t.ratio, ok = _equilibrate(st, run, du0, predict=True)
    t.solves += n
    t.converged = t.converged and ok
    if not fracture:
        return True
    cap = s.max_events if depth < s.max_halvings else None
    settled, ev, nb, n, r, ok = _cascade(st, run, cap)
    t.solves += n
    t.events += ev
    t.broken += nb
    if run.stats is not None:
        run.stats.break_events += ev
        run.stats.bonds_broken += nb
        run.stats.break_solves += n
        run.stats.uncapped += int(cap is None and ev > s.max_events)
    if not settled:  # back to the sub-increment's start
        fields, factors, (t.broken, t.events, t.ratio, t.converged) = saved
        for name, val in fields.items():
            getattr(st, name)[...] = val
        st.refresh_geometry()
        cond.factors.clear()
        cond.factors.update(factors)
        cond.apply(st)
        if run.stats is not None:
            run.stats.bonds_broken -= nb
        return False
    if ev:
        t.ratio = r
        t.converged = t.converged and ok
    return True


def _increment(st, cond, incr: Increment, k: int, run: _Run, bar: Progress, progress: bool,
               label: str) -> _Tally:
    """One increment: placement, then sub-increments, halved while a breakage cascade does not
    settle (down to ImplicitSettings.max_halvings)."""
    place_and_check(st, cond, incr, k)
    f0 = {n: float(cond.factors[n]) for n in incr.factors}
    controls = {}
    for name, target in incr.displacements_m.items():
        idx, c = cond.controls[name]
        controls[name] = (idx, c, st.u[idx, c].copy(), float(target))
    t = _Tally()
    s0, depth = 0.0, 0
    while s0 < 1.0:
        s1 = min(1.0, s0 + 0.5 ** depth)
        if _sub_increment(st, cond, incr, f0, controls, s1, depth, run, t):
            s0 = s1
            continue
        depth += 1
        t.halvings += 1
        if run.stats is not None:
            run.stats.halvings += 1
        if progress:
            bar.close()
            sys.stderr.write(f"dlsm: {label}: breakage cascade not settled after "
                             f"{run.settings.max_events} events: sub-increment halved "
                             f"(1/{2 ** depth} of the increment)\n")
    return t


def quasi_static(st, cond, increments: list[Increment],
                 settings: ImplicitSettings = ImplicitSettings(),
                 measure_sets: list[str] | None = None, progress: bool = True,
                 stats: ImplicitStats | None = None, system: LinearSystem | None = None,
                 checkpoint_path=None, checkpoint_every_steps: int = 0,
                 resume: bool = False) -> History:
    """The implicit twin of :func:`dlsm.solvers.explicit.quasi_static`: same increments, same
    placement rules (staged construction), same :class:`History` (``steps`` counts solves,
    ``broken`` the bonds broken in the increment).

    Per increment: place the named sets, apply the load factors, move displacement controls to
    their targets, then tangent solves (:func:`equilibrium_step`) until the unbalanced-force
    ratio is below ``settings.tol``. One :class:`LinearSystem` serves the whole run (pattern
    and AMG aggregation reused while the active bonds stay); ``system``: one to use (and leave
    open) instead, e.g. across calls of one increment each. ``stats``: filled with timings.

    Fracture (``st.settings.fracture``), event-driven: after each equilibrium, while some
    active bond has u_n >= u_n* (Eq. 11), break the most overloaded one (largest u_n / u_n*;
    normal and shear spring together, for good) and re-solve at the same load. If that cascade
    has not settled after ``settings.max_events`` events, the state goes back to the start of
    the (sub-)increment and it is taken in two halves (load factors and control targets
    linearly interpolated), down to ``settings.max_halvings`` halvings; at that depth the
    cascade runs until no bond is over u_n*. The pattern covers the placed bonds (broken ones
    get zero stiffness) and the matrix structure and AMG aggregation are kept across events
    (:class:`LinearSystem`, sticky). Events, re-solves and halvings go to ``stats``.

    Checkpoints (the explicit driver's keywords, :mod:`dlsm.checkpoint`): with
    ``checkpoint_path`` a checkpoint is written after every increment (state, conditions,
    history, and the solver's own state: the largest force sum seen, the linear system's
    :meth:`LinearSystem.checkpoint_state`); SIGINT/SIGTERM during an increment are acted on at
    its end, after its checkpoint (:class:`dlsm.solvers.run.Interrupts`: KeyboardInterrupt
    or SystemExit(143)). The increment is the unit: its solves (and a fracture increment's
    cascade and halvings) are not interrupted, so ``checkpoint_every_steps`` (>= 0) is accepted
    for the explicit driver's signature and ignored. ``resume``: continue from the checkpoint
    at checkpoint_path if there is one (finished increments skipped, ``st``, ``cond`` and a
    passed ``system`` restored in place; a checkpoint of other increments, settings or measured
    sets is refused): the result is bit for bit that of an uninterrupted run (the direct solve
    is a function of the matrix alone, the sticky mask is restored; on the GMRES + GAMG path
    the preconditioner is set up again with the values the interrupted run had set it up with
    and then reused, see :meth:`LinearSystem.restore_state`). ``stats`` counts the work done in
    this call only.
    """
    sets = check_run_arguments(st, measure_sets, checkpoint_path, checkpoint_every_steps, resume)
    fracture = bool(st.settings.fracture)
    own = system is None
    if own:
        system = linear_system_for(st, sticky=fracture)
    system.sticky = system.sticky or fracture
    system.keep_setup = system.keep_setup or checkpoint_path is not None
    patterns0, precs0 = system.patterns, system.preconditioners
    run = _Run(settings, system, stats, force_sum(st))
    ckf = RunCheckpoint(checkpoint_path, "implicit " + run_id(list(increments), settings, sets),
                        meta={"solver": "implicit"}, layout=st.layout)
    hist = History()
    start_k = 0
    ck = ckf.resume(st, cond, resume)
    if ck is not None:
        hist, start_k = ck.history, ck.increment_index
        run.force_max = float(ck.aux["force_max"])
        system.restore_state(ck.aux)
    progress = progress and st.layout.root  # a distributed run: rank 0 reports
    bar = Progress(len(increments), "dlsm implicit", enabled=progress)
    try:
        with Interrupts(checkpoint_path is not None) as intr:
            for k in range(start_k, len(increments)):
                incr = increments[k]
                label = incr.label or f"increment {k + 1}"
                t = _increment(st, cond, incr, k, run, bar, progress, label)
                check_finite(st, label)
                hist.append(st, cond, sets, label=label, steps=t.solves, ratio=t.ratio,
                            converged=t.converged, broken=t.broken)
                if stats is not None:
                    stats.events_per_increment.append(t.events)
                    stats.halvings_per_increment.append(t.halvings)
                bar.update(k + 1)
                if not t.converged and st.layout.root:
                    bar.close()
                    sys.stderr.write(f"dlsm: warning: {label}: {t.solves} implicit solves left the "
                                     f"unbalanced-force ratio at {t.ratio:.2e} > tol {settings.tol:.1e}\n")
                ckf.save(st, cond, hist, k + 1,
                         aux={"force_max": float(run.force_max), **system.checkpoint_state()})
                if intr.agreed(st.layout) is not None:
                    bar.close()
                    intr.stop(f"checkpoint after {label} written to {ckf.path}")
    finally:
        if own:
            system.close()
        if stats is not None:
            stats.patterns += system.patterns - patterns0
            stats.preconditioners += system.preconditioners - precs0
    bar.close()
    return hist
