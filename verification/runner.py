"""``python -m verification``: list, run and report the verification scenes.

    python -m verification list
    python -m verification run SCENE|all [--level test|quick|full] [--data FILE [--strain-unit U]
                                         [--columns MAP] [--strain-jitter TOL] [--q-zero Z]] [--json]
                                         [--resume] [--checkpoint-every N] [--keep-checkpoints]
    python -m verification report [--level quick]

Every run writes ``results/SCENE/LEVEL/summary.json`` (and the scene's CSV, PNG and VTU files).
A run of ``all`` keeps every scene already finished if it is interrupted.

Checkpoints and ``--resume`` (explicit solver). Every run checkpoints: each explicit
quasi-static solve of a scene writes ``results/SCENE/LEVEL/checkpoints/TAG.npz`` (TAG named
by the scene, see :meth:`verification.scene.RunContext.checkpoint`) after every increment and
every ``--checkpoint-every N`` relaxation steps (default 2000; 0: increment ends only), each
written atomically; ``checkpoints/run.json`` records the run's level and options (solver,
data file, --nu) and marks the scene as in progress. SIGINT (Ctrl-C) and SIGTERM during a
solve write a checkpoint of it, one line on stderr, and stop (exit 130 / 143); between solves
(FEM reference, plots) they stop at once, the finished solves being checkpointed already.
A killed run (even SIGKILL) loses at most N steps of the solve under way.

The rules, kept simple:
- without ``--resume`` a scene always runs afresh: its old checkpoints are removed first;
- with ``--resume`` a scene whose ``summary.json`` was written by a run with the same level
  and options, and that has no run in progress (no ``checkpoints/run.json``), is finished:
  it is skipped (its saved verdict is printed and counted). Any other scene runs, and each of
  its solves continues from its checkpoint (a finished solve restores its end state, the one
  under way continues at the step it stopped at, the others run as usual), so the result is
  bit for bit that of an uninterrupted run; checkpoints of a run with other options are
  refused (one-line error: run without ``--resume``). Wall times in a resumed scene's summary
  count the resumed part only (a note says so);
- ``summary.json`` is written atomically, and only then are the scene's checkpoints removed
  (``--keep-checkpoints``: kept, only ``run.json`` goes). Both solvers checkpoint.

Under ``mpirun -n K`` (either solver): every rank runs the scene's code, and every scene builds
each rank's part of its lattice alone (its owned particles and two ghost layers,
dlsm.solvers.distributed.box_part / scene_part) and reads out over the ranks. The FEM
references are distributed by dolfinx. Rank 0 writes results/ and reports/ and prints (a
scene's states as a .pvtu, one piece per rank, beside rank 0's results), the other ranks keep their files under ``results/.rank<r>/`` (their own checkpoints, so
``--resume`` works under the same ``mpirun``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shutil
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from dlsm.errors import InputError
from dlsm.material.triaxial_data import READER_DEFAULTS, add_reader_arguments, reader_options
from verification.registry import SCENES, available
from dlsm.io import jsonable, write_summary
from verification.scene import LEVELS, RunContext, SceneResult

RESULTS = Path("results")
CHECKPOINT_EVERY_STEPS = 2000  # default --checkpoint-every: a few seconds of a quick-level solve


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m verification", description="DC-DLSM verification suite")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the scenes")
    r = sub.add_parser("run", help="run one scene, or all")
    r.add_argument("scene", help="scene name, or 'all'")
    r.add_argument("--level", choices=LEVELS, default="quick")
    r.add_argument("--data", type=Path, default=None,
                   help="triaxial data CSV (the triaxial scene; read with the options below)")
    add_reader_arguments(r)
    r.add_argument("--nu", type=float, default=None, help="Poisson ratio (patch scene)")
    r.add_argument("--solver", choices=("explicit", "implicit"), default="explicit")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument("--results", type=Path, default=RESULTS, help="results folder (default: results)")
    r.add_argument("--resume", action="store_true",
                   help="skip finished scenes, continue the others from their checkpoints")
    r.add_argument("--checkpoint-every", type=int, default=CHECKPOINT_EVERY_STEPS, metavar="N",
                   help=f"checkpoint every N relaxation steps (default {CHECKPOINT_EVERY_STEPS}; "
                        "0: at increment ends only)")
    r.add_argument("--keep-checkpoints", action="store_true",
                   help="keep a finished scene's checkpoints (its final states)")
    rep = sub.add_parser("report", help="regenerate reports/ from saved results")
    rep.add_argument("--level", choices=LEVELS, default="quick")
    rep.add_argument("--results", type=Path, default=RESULTS)
    rep.add_argument("--out", type=Path, default=Path("reports"))
    return p


def run_record(level: str, data: Path | None, options: dict, solver: str) -> dict:
    """What makes two runs of a scene the same run (JSON types): level, solver, data file
    (absolute path), options. Stored in summary.json ("run") and checkpoints/run.json."""
    rec = {"level": level, "solver": solver, "data": str(Path(data).resolve()) if data else None,
           "options": dict(sorted(options.items()))}
    return json.loads(json.dumps(jsonable(rec)))


def finished_summary(out_dir: Path, record: dict) -> dict | None:
    """The saved summary of a finished run with this record, or None (see the module
    docstring: same record, no run in progress)."""
    path = Path(out_dir) / "summary.json"
    if (Path(out_dir) / "checkpoints" / "run.json").exists() or not path.is_file():
        return None
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    run = {k: v for k, v in (summary.get("run") or {}).items() if k != "finished"}
    return summary if run == record else None


def run_scene(name: str, level: str, *, data: Path | None, options: dict, solver: str,
              results: Path, checkpoint_every_steps: int = CHECKPOINT_EVERY_STEPS,
              resume: bool = False, keep_checkpoints: bool = False) -> SceneResult:
    """Run one scene and write its summary; returns the result. Checkpoints under
    ``results/name/level/checkpoints/`` (module docstring); ``resume``: continue from them
    (this function runs the scene; skipping a finished one is the caller's choice)."""
    scenes = available()
    if name not in scenes:
        known = ", ".join(scenes) or "none"
        raise InputError(f"unknown scene '{name}' (known: {known})")
    if data is not None and not data.is_file():
        raise InputError("data file not found", path=str(data))
    if checkpoint_every_steps < 0:
        raise InputError(f"--checkpoint-every {checkpoint_every_steps}: give 0 or a positive "
                         "number of steps")
    out_dir = results / name / level
    out_dir.mkdir(parents=True, exist_ok=True)
    ck_dir = out_dir / "checkpoints"
    record = run_record(level, data, options, solver)
    marker = ck_dir / "run.json"
    resumed = False
    if resume and marker.exists():
        try:
            before = json.loads(marker.read_text())
        except (OSError, ValueError):
            before = None
        if before != record:
            raise InputError(f"{ck_dir}: checkpoints of a run with other options ({before}, this "
                             f"run {record}); run without --resume to start afresh")
        for stray in ck_dir.glob(".*"):  # temporary files of a write cut short by SIGKILL
            stray.unlink()
        resumed = any(ck_dir.glob("*.npz"))
    elif ck_dir.exists():  # a fresh run, or nothing in progress: old checkpoints must not be used
        shutil.rmtree(ck_dir)
    write_summary(marker, record)
    ctx = RunContext(level=level, out_dir=out_dir, data_path=data, options=options, solver=solver,
                     checkpoint_dir=ck_dir, checkpoint_every_steps=checkpoint_every_steps,
                     resume=resume)
    t0 = time.perf_counter()
    result: SceneResult = scenes[name].run(ctx)
    result.notes.append(f"scene wall time {time.perf_counter() - t0:.1f} s")
    if resumed:
        result.notes.append("resumed from checkpoints: wall times count the resumed part only")
    summary = result.to_dict()
    import numba  # not at module level: `list` and `report` need no numba

    summary["run"] = {**record, "finished": datetime.datetime.now().strftime("%Y-%m-%d %H:%M")}
    summary["threads"] = int(numba.get_num_threads())
    write_summary(out_dir / "summary.json", summary)  # atomic; only then the checkpoints go
    if keep_checkpoints:
        marker.unlink()
    else:
        shutil.rmtree(ck_dir)
    return result


class Stopped(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a run. ``reported``: a solve wrote its checkpoint and said so
    (the solver calls the previous handler with frame None, see dlsm.solvers.run.Interrupts)."""

    def __init__(self, signum: int, reported: bool):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.reported = reported


def _on_signal(signum, frame) -> None:
    raise Stopped(signum, reported=frame is None)


@contextmanager
def _stop_on_signals():
    """SIGINT and SIGTERM raise :class:`Stopped` (main thread only; handlers restored)."""
    prev = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) is not signal.SIG_IGN:
                prev[sig] = signal.signal(sig, _on_signal)
    try:
        yield
    finally:
        for sig, h in prev.items():
            signal.signal(sig, h if h is not None else signal.SIG_DFL)


def _print_human(result: SceneResult) -> None:
    verdict = "PASSED" if result.passed else "FAILED"
    print(f"== {result.scene} [{result.level}]: {verdict}")
    for name, ok in result.checks.items():
        tol = result.tolerances[name]
        value = result.metrics.get(name)
        shown = f"{value:.4g}" if isinstance(value, (int, float)) else repr(value)
        print(f"   {'ok ' if ok else 'BAD'} {name} = {shown} (limit {tol.limit:g}: {tol.reason})")
    for m, s in result.methods.items():
        print(f"   {m}: " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                      for k, v in s.to_dict().items()))


def _print_skipped(summary: dict, out_dir: Path, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary))
        return
    verdict = "PASSED" if summary.get("passed") else "FAILED"
    print(f"== {summary.get('scene')} [{summary.get('level')}]: {verdict} (finished earlier, "
          f"{out_dir / 'summary.json'}; skipped by --resume)")


def mpi_rank() -> tuple[int, int]:
    """(rank, size) of this process under mpirun (Open MPI or MPICH/Hydra environment), (0, 1)
    otherwise (mpi4py is imported only then)."""
    for var in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE"):
        if int(os.environ.get(var, "1")) > 1:
            from mpi4py import MPI

            return MPI.COMM_WORLD.rank, MPI.COMM_WORLD.size
    return 0, 1


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    rank, _ = mpi_rank()
    if rank > 0:  # see the module docstring: rank 0 speaks and writes the results
        if args.command == "report":
            return 0
        args.results = args.results / f".rank{rank}"
        sys.stdout = sys.stderr = open(os.devnull, "w")
    try:
        if args.command == "list":
            mods = available()
            for name in SCENES:
                desc = mods[name].DESCRIPTION if name in mods else "(not yet available)"
                print(f"{name:16s} {desc}")
            return 0
        if args.command == "report":
            from verification.report import write_report

            path = write_report(args.results, args.level, args.out)
            print(f"report written: {path}")
            return 0
        options = {"nu": args.nu} if args.nu is not None else {}
        reader = reader_options(args)
        if args.data is not None:
            options["reader"] = reader
        elif reader != READER_DEFAULTS:
            raise InputError("--strain-unit, --columns, --strain-jitter and --q-zero read the "
                             "--data file: give --data too")
        names = list(available()) if args.scene == "all" else [args.scene]
        if args.scene != "all" and args.scene not in available():
            raise InputError(f"unknown scene '{args.scene}' (known: {', '.join(available()) or 'none'})")
        from dlsm.warmup import compile_kernels

        # compile the kernels before anything is timed (a fresh checkout: ~40 s, then cached)
        t_compile = compile_kernels()
        if t_compile > 5.0:
            print(f"verification: numba kernels compiled in {t_compile:.0f} s (cached from now on)",
                  file=sys.stderr)
        failed = 0
        current = names[0]
        with _stop_on_signals():
            for name in names:
                current = name
                if args.resume and name in available():
                    saved = finished_summary(args.results / name / args.level,
                                             run_record(args.level, args.data, options, args.solver))
                    if saved is not None:
                        failed += not saved.get("passed", False)
                        _print_skipped(saved, args.results / name / args.level, args.json)
                        continue
                res = run_scene(name, args.level, data=args.data, options=options,
                                solver=args.solver, results=args.results,
                                checkpoint_every_steps=args.checkpoint_every, resume=args.resume,
                                keep_checkpoints=args.keep_checkpoints)
                failed += not res.passed
                if args.json:
                    print(json.dumps(res.to_dict()))
                else:
                    _print_human(res)
            if args.scene == "all":
                from verification.cost import run_cost
                from verification.report import write_report

                run_cost(args.level, args.results)

                if rank == 0:
                    print(f"report written: {write_report(args.results, args.level, Path('reports'))}")
        return 1 if failed else 0
    except InputError as exc:
        print(f"verification: error: {exc}", file=sys.stderr)
        return 2
    except FloatingPointError as exc:  # a diverged solve: say so in one line, keep what finished
        print(f"verification: error: {exc}; finished scenes are kept under results/", file=sys.stderr)
        return 1
    except Stopped as exc:
        if not exc.reported:  # else the solver has said where its checkpoint is, in one line
            print(f"verification: {exc} received: {current} stopped; its finished solves are "
                  f"checkpointed, continue with --resume", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("verification: interrupted; finished scenes and checkpoints are kept under "
              "results/ (continue with --resume)", file=sys.stderr)
        return 130
