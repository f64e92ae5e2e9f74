"""The run machinery the explicit and implicit drivers share: increments, the history of a run,
progress bars, interrupts (Ctrl-C / SIGTERM: write a checkpoint, then stop), run
fingerprints, checkpoint save and resume, and the checks of a run's arguments."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dlsm import checkpoint as ckp
from dlsm.conditions import Conditions, activate
from dlsm.errors import InputError
from dlsm.layout import SERIAL
from dlsm.operations import update_stress_and_tangent
from dlsm.state import State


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


@dataclass
class History:
    """Per increment: label, steps (explicit time steps or implicit solves), unbalanced-force
    ratio, converged, load factors, bonds broken, mass scaling (min, max of m_inert / m), dt (s),
    and for every measured set the mean displacement (m, 3), the sum of support reactions
    -(net force) (N, 3) and of applied external forces (N, 3)."""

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

    def append(self, st: State, cond: Conditions, sets: list[str], *, label: str, steps: int,
               ratio: float, converged: bool, broken: int,
               mass_scaling: tuple[float, float] = (1.0, 1.0), dt: float = 0.0) -> None:
        """Record a finished increment: its figures and the measured sets' means and sums."""
        self.label.append(label)
        self.steps.append(int(steps))
        self.ratio.append(float(ratio))
        self.converged.append(bool(converged))
        self.factors.append(dict(cond.factors))
        self.broken.append(int(broken))
        self.mass_scaling.append(mass_scaling)
        self.dt.append(dt)
        own, lay = st.layout.owned, st.layout  # a distributed state: owned rows, summed over ranks
        for name in sets:
            idx = st.lattice.sets[name]
            if own is not None:
                idx = idx[own[idx]]
            count = lay.sum(float(idx.size))
            self.mean_u.setdefault(name, []).append(lay.sum(st.u[idx].sum(axis=0)) / count)
            self.reaction.setdefault(name, []).append(lay.sum(-st.force[idx].sum(axis=0)))
            self.applied.setdefault(name, []).append(lay.sum(st.fext[idx].sum(axis=0)))

    def extend(self, other: "History") -> None:
        """Append another run's increments (a run continued by a second solve)."""
        for k, v in vars(other).items():
            mine = getattr(self, k)
            if isinstance(v, dict):
                for name, vals in v.items():
                    mine.setdefault(name, []).extend(vals)
            else:
                mine.extend(v)

    def arrays(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(mean displacement (n_inc, 3), reaction (n_inc, 3)) of a measured set."""
        return np.array(self.mean_u[name]), np.array(self.reaction[name])

    def to_dict(self) -> dict:
        """For JSON summaries (units in the key names)."""
        return {
            "label": self.label, "steps": self.steps, "ratio": self.ratio,
            "converged": self.converged, "factors": self.factors, "broken": self.broken,
            "mean_u_m": {k: np.asarray(v).tolist() for k, v in self.mean_u.items()},
            "reaction_n": {k: np.asarray(v).tolist() for k, v in self.reaction.items()},
            "applied_n": {k: np.asarray(v).tolist() for k, v in self.applied.items()},
            "mass_scaling_min_max": self.mass_scaling, "dt_s": self.dt,
        }

    def checkpoint_dict(self) -> dict:
        """Exact JSON (floats written with repr, so they come back bit for bit)."""
        return {
            "label": list(self.label), "steps": [int(s) for s in self.steps],
            "ratio": [float(r) for r in self.ratio], "converged": [bool(c) for c in self.converged],
            "factors": [{k: float(v) for k, v in f.items()} for f in self.factors],
            "broken": [int(b) for b in self.broken],
            "mean_u": {k: [np.asarray(x, float).tolist() for x in v] for k, v in self.mean_u.items()},
            "reaction": {k: [np.asarray(x, float).tolist() for x in v] for k, v in self.reaction.items()},
            "applied": {k: [np.asarray(x, float).tolist() for x in v] for k, v in self.applied.items()},
            "mass_scaling": [[float(a), float(b)] for a, b in self.mass_scaling],
            "dt": [float(x) for x in self.dt],
        }

    @classmethod
    def from_checkpoint_dict(cls, d: dict) -> "History":
        arr = {k: {n: [np.array(x, dtype=float) for x in v] for n, v in d[k].items()}
               for k in ("mean_u", "reaction", "applied")}
        return cls(label=list(d["label"]), steps=list(d["steps"]), ratio=list(d["ratio"]),
                   converged=list(d["converged"]), factors=[dict(f) for f in d["factors"]],
                   broken=list(d["broken"]), mean_u=arr["mean_u"], reaction=arr["reaction"],
                   applied=arr["applied"], mass_scaling=[tuple(x) for x in d["mass_scaling"]],
                   dt=list(d["dt"]))


class Progress:
    """A progress bar on stderr (tqdm), shown once a run has taken ``after_s`` seconds and only
    when stderr is a terminal; ``update(done, note)`` sets the absolute progress."""

    def __init__(self, total: int, label: str = "dlsm", after_s: float = 3.0, enabled: bool = True):
        quiet = not (enabled and sys.stderr is not None and sys.stderr.isatty())
        self._bar = tqdm(total=max(1, int(total)), desc=label, delay=after_s, disable=quiet,
                         leave=False, dynamic_ncols=True, mininterval=0.5,
                         bar_format="{desc} {percentage:5.1f}%|{bar:30}| {elapsed} {postfix}")

    def update(self, done: float, note: str = "") -> None:
        """``done`` out of ``total`` units (may be fractional)."""
        if self._bar.disable:
            return
        self._bar.n = min(float(done), self._bar.total)
        self._bar.set_postfix_str(note, refresh=False)
        self._bar.refresh()

    def close(self) -> None:
        """Clear the bar (before a warning line, or at the end)."""
        self._bar.close()


class Interrupts:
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

    def agreed(self, layout) -> int | None:
        """The pending signal as every process of ``layout`` sees it (a distributed run: the
        ranks receive a signal at different moments, so they agree at each check, one MPI
        maximum, and all stop at the same point); None if none is pending."""
        if not self.enabled or layout.owned is None:
            return self.pending
        agreed = int(layout.max(float(self.pending or 0)))
        self.pending = agreed or None
        return self.pending

    def _handler(self, signum, frame) -> None:
        if self.pending == signal.SIGINT and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.pending = signum

    def __enter__(self) -> "Interrupts":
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


def run_id(increments: list[Increment], settings, sets: list[str]) -> str:
    """A fingerprint of a quasi-static run's inputs (increments, a settings dataclass, measured
    sets): a checkpoint resumes only the run that wrote it."""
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


def place_and_check(st: State, cond: Conditions, incr: Increment, k: int) -> None:
    """An increment's placement (staged construction: the named sets become active, the DC
    tangent of the new particles is evaluated) and the check that its loads and displacement
    controls exist; shared by the explicit and implicit drivers."""
    for s in incr.activate:
        activate(st, cond.set(s))
    if incr.activate and st.is_dc:
        update_stress_and_tangent(st, dc=True)
    for name in incr.factors:
        if name not in cond.loads:
            raise InputError(f"increment {k}: no load named {name!r} (have {sorted(cond.loads)})")
    for name in incr.displacements_m:
        if name not in cond.controls:
            raise InputError(f"increment {k}: no displacement control {name!r}")


@dataclass
class RunCheckpoint:
    """Where a run checkpoints (``path`` None: nowhere) and the fingerprint that ties a file to
    the run that wrote it; ``meta`` is stored with every save."""

    path: str | Path | None
    run_id: str
    meta: dict = field(default_factory=dict)
    refused: str = "another quasi-static run (other solver, increments, settings or measured sets)"
    layout: object = SERIAL  # a distributed run: each rank its own file (layout.checkpoint_file)

    def __post_init__(self) -> None:
        if self.path is not None:
            self.path = self.layout.checkpoint_file(self.path)

    def resume(self, st: State, cond: Conditions, resume: bool) -> ckp.Checkpoint | None:
        """With ``resume`` and a file at ``path``: restore it into ``st`` and ``cond`` in place
        and return it (its history as a :class:`History`); else None. A file of another run is
        refused (InputError, one line)."""
        if not (resume and self.path is not None):
            return None
        # a distributed run resumes only if every rank has its file, all of the same point
        if not self.layout.min(float(os.path.exists(self.path))):
            return None
        ck = ckp.read_checkpoint(self.path)
        if ck.meta.get("run") != self.run_id:
            raise InputError(f"{self.path}: checkpoint written by {self.refused}; remove it or "
                             "use another path")
        steps = float(ck.state.steps)
        if self.layout.min(steps) != self.layout.max(steps):
            raise InputError(f"{self.path}: the ranks' checkpoints are of different points (a rank "
                             "was killed while they were written); remove them to start again")
        ckp.restore_into(st, cond, ck)
        if ck.history is not None:
            ck.history = History.from_checkpoint_dict(ck.history)
        return ck

    def save(self, st: State, cond: Conditions, hist: History | None, k_done: int,
             partial: dict | None = None, aux: dict | None = None) -> None:
        """Write the checkpoint (atomically), if this run has a path."""
        if self.path is None:
            return
        ckp.save_checkpoint(self.path, st, cond, None if hist is None else hist.checkpoint_dict(),
                            k_done, partial, {"run": self.run_id, **self.meta}, aux)
        self.layout.max(0.0)  # a distributed run: every rank's file written before any stops
