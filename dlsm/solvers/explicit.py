"""Explicit stepping (Eqs. 11-25): dynamics and the damped quasi-static driver.

One step (:func:`dlsm.operations.explicit_step`), with v the half-step velocity that moved the
particles to their current u:
  1. local strain rate of every particle from v (least squares, Eqs. 18-19);
  2. bond forces F^t = F^{t-dt} + k v dt (Eqs. 11, 15-20), breakage check if fracture is on;
  3. per particle: force sum (+ external), fabric stress (Eq. 24), DC update (E_t, nu_t ->
     k_n, k_s), v and u update with local damping (Eqs. 21-23).
The total form (linear elastic only) uses u in 1-2 and sets F = k u.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from dlsm import operations as ops
from dlsm.conditions import Conditions
from dlsm.errors import InputError
from dlsm.layout import SERIAL
from dlsm.material.models import ElasticMaterial, zones
from dlsm.solvers.run import (History, Increment, Interrupts, Progress, RunCheckpoint,
                              check_run_arguments, place_and_check, run_id)
from dlsm.state import NU_STABLE_MAX, State


# --------------------------------------------------------------------------------------------
# the time step and its guards: stability bound, nu limit, non-finite state
# --------------------------------------------------------------------------------------------



def critical_dt(st: State) -> float:
    """min over placed particles with bonds of sqrt(m_inert / K_i) (s); the step is
    dt_safety times this (a Gershgorin bound of the largest eigenfrequency; verified by the
    undamped energy test)."""
    # one parallel pass, no temporaries: sqrt of the least m/K_i, which is min sqrt(m/K_i)
    # exactly (sqrt is monotonic and correctly rounded)
    return float(np.sqrt(ops.min_mass_stiffness_ratio(st, moving_only=False)))


def set_time_step(st: State) -> float:
    """st.dt = dt_safety * critical_dt (recomputed whenever stiffnesses or masses change), the
    least over the layout's processes."""
    st.dt = st.layout.min(st.settings.dt_safety * critical_dt(st))
    if not np.isfinite(st.dt):
        st.dt = 1.0
    return st.dt


DT_TOLERANCE = 1e-12  # round-off of dt_safety * critical_dt  # round-off of dt_safety * critical_dt


def moving_critical_dt(st: State) -> float:
    """min sqrt(m_inert / K_i) (s) over placed particles with bonds and at least one free
    (not restrained) component: particles held in every component do not integrate and cannot
    go unstable. >= :func:`critical_dt`, so a step from :func:`set_time_step` always passes."""
    return float(np.sqrt(ops.min_mass_stiffness_ratio(st, moving_only=True)))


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
    """Refuse (InputError) a linear elastic nu above the paper lattice's measured stability
    limit :data:`dlsm.state.NU_STABLE_MAX` when the state runs shear_model "paper": from
    nu = 0.45 its 18-neighbour simple-cubic lattice has growing modes (negative real eigenvalues
    of its stiffness) and any run diverges. We refuse rather than cap: capping would silently
    run a different material. The volumetric model is stable for any nu < 0.5."""
    for m in zones(st.material):
        if (st.settings.shear_model == "paper" and isinstance(m, ElasticMaterial)
                and m.nu > NU_STABLE_MAX):
            raise InputError(
                f"elastic material: nu = {m.nu} exceeds the paper lattice's stability limit "
                f"{NU_STABLE_MAX} (unstable modes from 0.45); use nu <= {NU_STABLE_MAX} or "
                "shear_model 'volumetric'")


_AXES = "xyz"
_COMPONENTS = {3: "xyz", 6: ("xx", "yy", "zz", "xy", "yz", "xz")}


def check_finite(st: State, where: str) -> None:
    """Raise FloatingPointError naming the step, ``where`` (increment/stage label), the particle
    (or bond) and the quantity of the first non-finite value in the state, if any; on a
    distributed state every rank raises the lowest failing rank's message (collective)."""
    msg = st.layout.first_message(_first_nonfinite(st, where))
    if msg is not None:
        raise FloatingPointError(msg)


def _first_nonfinite(st: State, where: str) -> str | None:
    """check_finite's message for this process's state, or None."""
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
        return f"step {st.steps}, {where}: {name} of particle {i} is {val}{comp}"
    ok = np.isfinite(st.bforce)
    if not ok.all():
        b, c = (int(x) for x in np.argwhere(~ok)[0])
        name = "normal force" if c == 0 else f"shear force (component {_AXES[c - 1]})"
        return (f"step {st.steps}, {where}: {name} of the bond between particle "
                f"{int(st.bond_i[b])} and particle {int(st.bond_j[b])} (bond {b}) is {st.bforce[b, c]}")
    if not (np.isfinite(st.dt) and np.isfinite(st.time)):
        return f"step {st.steps}, {where}: time step {st.dt} / time {st.time} not finite"
    return None


def scale_masses(st: State) -> tuple[float, float]:
    """Mass scaling for quasi-static runs: m_inert_i = K_i (kg, with K_i in N/m) so that every
    particle has the same critical step (1 s of fictitious time); the static solution does not
    depend on the masses. Returns (min, max) of m_inert / m over particles with bonds."""
    K = ops.particle_stiffness(st)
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
# stepping
# --------------------------------------------------------------------------------------------
def keep_stable(st: State, mass_scaling: bool, broken: int, dc: bool = True) -> None:
    """After a chunk of steps: if stiffnesses may have changed (a DC state updated along the
    steps, ``dc``, or ``broken`` bonds broke), rescale the masses (quasi-static runs) or
    recompute the time step, so the next steps stay below the critical step."""
    if not ((st.is_dc and dc) or broken):
        return
    if mass_scaling:
        scale_masses(st)
    else:
        set_time_step(st)


def advance(st: State, n_steps: int, want_stress: bool = True, dc: bool = True) -> int:
    """Take n_steps explicit steps with dt = st.dt (:func:`dlsm.operations.explicit_step`).
    Returns the number of bonds that broke.

    dc: a DC state updates its tangent every EngineSettings.dc_interval steps (False: it keeps
    the tangent it has). The stress is recomputed on every DC step and on the last step (if
    want_stress).
    Refuses (FloatingPointError, one line) a dt above the critical step of the particles that
    move (see :func:`check_time_step`): a step past it grows without bound."""
    if n_steps > 0:
        check_time_step(st)
    interval = st.settings.dc_interval
    frac = st.settings.fracture  # bonds broken, counted once over a distributed state's ranks
    before = st.layout.broken_bonds(st) if frac else 0
    with ops.threads_for(st):
        for k in range(n_steps):
            do_dc = dc and st.is_dc and (st.steps % interval == 0)
            ops.explicit_step(st, do_dc, want_stress and k == n_steps - 1)
            st.layout.sync(st)  # a distributed state: the owners' fields to the ghosts
    return st.layout.broken_bonds(st) - before if frac else 0


def total_energy(st: State) -> float:
    """Kinetic + stored energy (J) at the time of the last force evaluation: the kinetic part
    uses the mean of the half-step velocities around it (leapfrog), which :func:`dynamic`
    keeps in st.extra["v_prev"]."""
    v_prev = st.extra.get("v_prev", st.v)
    vm = 0.5 * (v_prev + st.v)
    return ops.kinetic_energy(st, vm) + ops.stored_energy(st)


# --------------------------------------------------------------------------------------------
# the damped quasi-static driver
# --------------------------------------------------------------------------------------------
@dataclass
class RelaxResult:
    steps: int
    ratio: float
    converged: bool
    broken: int


def relax(st: State, tol: float, max_steps: int, rescale_masses: bool,
          progress: Progress | None = None, done_before: int = 0, *, where: str = "relaxation",
          start: RelaxResult | None = None, on_chunk=None, dc: bool = True) -> RelaxResult:
    """Step until the unbalanced-force ratio < tol (checked every check_interval steps) or
    max_steps; non-convergence is returned, the caller reports it. ``done_before``: increments
    finished before this one (for the progress bar). ``where``: the increment/stage label for
    the non-finite guard (:func:`check_finite`, run every check_interval steps). ``start``:
    continue a relaxation that stopped after start.steps steps (checkpoint resume).
    ``on_chunk(result_so_far)`` runs after every chunk that did not converge, at a point where
    the state is complete (masses rescaled): checkpoints and interruptions happen there.
    ``dc``: a DC state updates its tangent along the steps (see :func:`advance`)."""
    ci = st.settings.check_interval
    steps = start.steps if start is not None else 0
    broken = start.broken if start is not None else 0
    ratio = start.ratio if start is not None else np.inf
    while steps < max_steps:
        n = min(ci, max_steps - steps)
        broken += advance(st, n, dc=dc)
        steps += n
        check_finite(st, where)
        ratio = ops.unbalanced_ratio(st)
        if not np.isfinite(ratio):
            raise FloatingPointError(f"step {st.steps}, {where}: unbalanced-force ratio is {ratio} "
                                     f"(dt = {st.dt:.3e} s); check nu (stability) and dt_safety")
        if ratio < tol:
            return RelaxResult(steps, ratio, True, broken)
        keep_stable(st, rescale_masses, broken, dc)
        if progress is not None:  # this increment's share: log of the ratio on its way to tol
            share = min(1.0, max(0.0, np.log(ratio) / np.log(tol))) if 0 < ratio < 1 else 0.0
            progress.update(done_before + share, f"step {st.steps}, ratio {ratio:.1e} (tol {tol:.0e})")
        if on_chunk is not None:
            on_chunk(RelaxResult(steps, ratio, False, broken))
    return RelaxResult(steps, ratio, False, broken)


@dataclass(frozen=True)
class QuasiStaticSettings:
    """tol: unbalanced-force ratio that ends an increment's relaxation; max_steps: step cap per
    increment (hitting it is recorded and warned about, never silent); ramp_steps: steps over
    which an increment's displacement controls and load factors go from their old to their new
    values (loads in up to LOAD_RAMP_LEVELS equal stages); mass_scaling: scale inertial masses
    (always reported in the history); warn_at_cap: warn on stderr when an increment hits
    max_steps (False for a caller that relaxes in chunks of max_steps and judges convergence
    itself, as dam-seismic does; the history records it either way).

    dc_scheme (Duncan-Chang states): "trapezoidal" (default) takes each increment twice:
    relaxed with the tangent at the equilibrium it starts from (the predictor), then again from
    its start with the mean of that tangent and the one at the predicted end (Heun; second
    order, twice the steps, as the implicit solver's default). "euler" stops after the
    predictor (first order). Within a relaxation the tangent is fixed: each is a linear
    problem, whose static answer does not depend on the path the damped dynamics takes to it.
    "step": the paper's update of the tangent from each particle's stress at
    every step: the loading path then matters (an increment applied faster than the lattice
    spreads it sends a stress front that takes the particles along another stress path, and
    relaxing does not undo it), and the ramp must be long; at nu near 0.5, where shear waves
    are many times slower than the bulk ones the masses are scaled for, far longer than
    :func:`ramp_for` gives (measured: docs/measurements.md, explicit loading ramp)."""

    tol: float = 1e-5
    max_steps: int = 20000
    ramp_steps: int = 100
    mass_scaling: bool = True
    dc_scheme: str = "trapezoidal"
    warn_at_cap: bool = True

    def __post_init__(self) -> None:
        if self.dc_scheme not in ("trapezoidal", "euler", "step"):
            raise InputError("quasi-static settings: dc_scheme must be 'trapezoidal', 'euler' or "
                             f"'step', got {self.dc_scheme!r}")


LOAD_RAMP_LEVELS = 20


RAMP_STEPS_PER_PARTICLE = 40


def ramp_for(lattice, axis: int | None = None, minimum: int = 100, layout=SERIAL) -> int:
    """Ramp length (steps) for a lattice: RAMP_STEPS_PER_PARTICLE per particle across its extent
    along ``axis`` (the loading direction; None: the widest extent), at least ``minimum`` (see
    QuasiStaticSettings); the whole lattice's extent over the ranks of a distributed
    ``layout``."""
    x0 = lattice.x0
    ext = layout.max(x0.max(axis=0)) + layout.max(-x0.min(axis=0))
    across = float(ext[axis] if axis is not None else np.max(ext)) / lattice.spacing + 1.0
    return max(int(minimum), int(np.ceil(RAMP_STEPS_PER_PARTICLE * across)))


def quasi_static(st: State, cond: Conditions, increments: list[Increment],
                 settings: QuasiStaticSettings = QuasiStaticSettings(),
                 measure_sets: list[str] | None = None, progress: bool = True,
                 checkpoint_path=None, checkpoint_every_steps: int = 0,
                 resume: bool = False) -> History:
    """Run load/displacement increments, each relaxed to equilibrium (damped, Eq. 23).

    Mass scaling, if on, is applied before every increment (and every phase of a trapezoidal
    one) and whenever stiffnesses change; its range is in History.mass_scaling. An increment
    that hits the step cap is flagged in History.converged and warned about on stderr. Every
    check_interval steps the state is checked for NaN/inf (FloatingPointError naming step,
    increment, particle and quantity). Duncan-Chang increments follow settings.dc_scheme.

    checkpoint_path: write a checkpoint (:mod:`dlsm.checkpoint`) after every increment and,
    if checkpoint_every_steps > 0, every that many relaxation steps (at the next multiple of
    check_interval); SIGINT/SIGTERM then write one before the run stops (see
    :class:`dlsm.solvers.run.Interrupts`). resume: continue from the checkpoint at
    checkpoint_path if there is one (finished increments are skipped, an unfinished one
    continues where it stopped): ``st`` and ``cond`` must be built as for the first run; they
    are overwritten in place and the result is bit for bit that of an uninterrupted run. One
    path per quasi_static call: a checkpoint written by a call with other increments or
    settings is refused (InputError)."""
    if st.settings.chi <= 0.0:
        raise InputError("quasi-static run needs local damping: engine settings chi > 0")
    check_material(st)
    sets = check_run_arguments(st, measure_sets, checkpoint_path, checkpoint_every_steps, resume)
    ckf = RunCheckpoint(checkpoint_path, run_id(increments, settings, sets), layout=st.layout)
    hist = History()
    start_k = 0
    partial = None
    ck = ckf.resume(st, cond, resume)
    if ck is not None:
        hist, start_k, partial = ck.history, ck.increment_index, ck.partial
    heun = st.is_dc and settings.dc_scheme == "trapezoidal"
    step_dc = settings.dc_scheme == "step"

    bar = Progress(len(increments), "dlsm quasi-static", enabled=progress and st.layout.root)
    with Interrupts(checkpoint_path is not None) as intr:
        for k in range(start_k, len(increments)):
            incr = increments[k]
            where = f"increment {k + 1}" + (f" {incr.label!r}" if incr.label else "")
            if partial is not None and partial["increment"] == k:  # resume inside it
                phase, done, done_broken = partial["phase"], partial["done"], partial["done_broken"]
                ms = tuple(partial["ms"])
                steps, broken = partial["ramp_steps"], partial["ramp_broken"]
                start = RelaxResult(partial["relax_steps"], partial["ratio"], False,
                                    partial["relax_broken"])
                partial = None
            else:
                place_and_check(st, cond, incr, k)
                phase, done, done_broken, start = 0, 0, 0, None
                ms, steps, broken = _begin_phase(st, cond, incr, settings, where, tangent=True,
                                                 save_start=heun)
            while True:
                def part_of(r: RelaxResult, k=k, phase=phase, done=done, done_broken=done_broken,
                            ms=ms, steps=steps, broken=broken) -> dict:
                    return {"increment": k, "phase": phase, "done": done,
                            "done_broken": done_broken, "ms": [float(x) for x in ms],
                            "ramp_steps": steps, "ramp_broken": broken, "relax_steps": r.steps,
                            "ratio": float(r.ratio), "relax_broken": r.broken}

                if start is None and intr.agreed(st.layout) is not None:  # in the ramp
                    ckf.save(st, cond, hist, k, part_of(RelaxResult(0, np.inf, False, 0)))
                    bar.close()
                    intr.stop(f"checkpoint of {where} written to {ckf.path}")
                last = [start.steps if start is not None else 0]

                def on_chunk(r: RelaxResult, part_of=part_of, where=where, last=last) -> None:
                    due = checkpoint_every_steps > 0 and r.steps - last[0] >= checkpoint_every_steps
                    pending = intr.agreed(st.layout) is not None  # every rank alike
                    if due or pending:
                        ckf.save(st, cond, hist, k, part_of(r))
                        last[0] = r.steps
                    if pending:
                        bar.close()
                        intr.stop(f"checkpoint at step {st.steps} of {where} written to {ckf.path}")

                res = relax(st, settings.tol, settings.max_steps - done - steps,
                            settings.mass_scaling, bar, k, where=where, start=start,
                            on_chunk=on_chunk, dc=step_dc)
                done += steps + res.steps
                done_broken += broken + res.broken
                start = None
                if not heun or phase == 1 or not res.converged:
                    break  # (a predictor that hit the step cap has no end to correct with)
                # Heun: the tangent at the predicted end, then the increment again from its
                # start with the mean of the two tangents
                _to_mean_tangent(st, cond)
                phase = 1
                ms, steps, broken = _begin_phase(st, cond, incr, settings, where, tangent=False)
            if heun:
                _drop_start(st)
            hist.append(st, cond, sets, label=incr.label or f"increment {k + 1}", steps=done,
                        ratio=res.ratio, converged=res.converged, broken=done_broken,
                        mass_scaling=ms, dt=st.dt)
            if not res.converged and settings.warn_at_cap and st.layout.root:
                bar.close()
                sys.stderr.write(f"dlsm: warning: {hist.label[-1]} stopped at the step cap "
                                 f"({done} steps) with unbalanced-force ratio {res.ratio:.2e} "
                                 f"> tol {settings.tol:.1e}\n")
            ckf.save(st, cond, hist, k + 1, None)
            if intr.agreed(st.layout) is not None:
                bar.close()
                intr.stop(f"checkpoint after {where} written to {ckf.path}")
    bar.close()
    return hist


# what an increment changes (kept at its start for the trapezoidal scheme's second phase, in
# State.extra so that a checkpoint inside the increment carries it)
_START_FIELDS = ("u", "v", "bforce", "stress", "surface_stress", "force", "E_t", "nu_t", "kn_p",
                 "ks_p", "kv_p", "pvol", "cell_p", "vscale", "dc_flags", "bond_state", "just_broken")
_START = "increment_start."


def _save_start(st: State, cond: Conditions) -> None:
    for name in _START_FIELDS:
        st.extra[_START + name] = getattr(st, name).copy()
    st.extra[_START + "factors"] = dict(cond.factors)


def _drop_start(st: State) -> None:
    for key in [k for k in st.extra if k.startswith(_START)]:
        del st.extra[key]


def _to_mean_tangent(st: State, cond: Conditions) -> None:
    """Heun's corrector start: the tangent at the predicted end (the equilibrium just reached),
    the state back at the increment's start, the spring constants the mean of the two."""
    ops.update_stress_and_tangent(st, dc=True)
    end = {name: getattr(st, name).copy() for name in ("kn_p", "ks_p", "kv_p")}
    for name in _START_FIELDS:
        getattr(st, name)[...] = st.extra[_START + name]
    st.refresh_geometry()
    cond.factors.clear()
    cond.factors.update(st.extra[_START + "factors"])
    cond.apply(st)
    for name, val in end.items():
        getattr(st, name)[:] = 0.5 * (getattr(st, name) + val)


def _begin_phase(st: State, cond: Conditions, incr: Increment, settings: QuasiStaticSettings,
                 where: str, tangent: bool, save_start: bool = False) -> tuple[tuple, int, int]:
    """An increment's (or a trapezoidal one's second phase's) start: the DC tangent at the
    equilibrium it starts from (``tangent``, dc_scheme "euler" and "trapezoidal"), the state
    kept for the second phase (``save_start``), mass scaling, load factors, the displacement
    ramp. Returns (mass scaling (min, max), steps taken, bonds broken)."""
    step_dc = settings.dc_scheme == "step"
    if tangent and st.is_dc and not step_dc:
        ops.update_stress_and_tangent(st, dc=True)
    if save_start:
        _save_start(st, cond)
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
            b = advance(st, n_c, dc=step_dc)
            broken += b
            steps += n_c
            check_finite(st, where)
            keep_stable(st, settings.mass_scaling, b, step_dc)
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
    chunk end and stop (see :class:`dlsm.solvers.run.Interrupts`). resume: continue from the checkpoint at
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
    ckf = RunCheckpoint(checkpoint_path, f"dynamic n_steps={int(n_steps)} every={int(every)}",
                        refused=f"another run (not a dynamic run of {n_steps} steps, every {every})")
    done = 0
    ck = ckf.resume(st, cond, resume)
    if ck is not None:
        done = int(ck.partial["done"])

    def save() -> None:
        ckf.save(st, cond, None, int(done >= n_steps), {"done": done})

    bar = Progress(n_steps, "dlsm dynamic", enabled=progress)
    ci = st.settings.check_interval
    chunk = min(ci, every) if every else ci
    last = done
    with Interrupts(checkpoint_path is not None) as intr:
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
