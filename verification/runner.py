"""``python -m verification``: list, run and report the verification scenes.

    python -m verification list
    python -m verification run SCENE|all [--level test|quick|full] [--data FILE] [--json]
    python -m verification report [--level quick]

Every run writes ``results/SCENE/LEVEL/summary.json`` (and the scene's CSV, PNG and VTU files).
A run of ``all`` keeps every scene already finished if it is interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from dlsm.errors import InputError
from verification.registry import SCENES, available
from dlsm.io import write_summary
from verification.scene import LEVELS, RunContext, SceneResult

RESULTS = Path("results")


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
    r.add_argument("--data", type=Path, default=None, help="triaxial data CSV (project format)")
    r.add_argument("--nu", type=float, default=None, help="Poisson ratio (patch scene)")
    r.add_argument("--solver", choices=("explicit", "implicit"), default="explicit")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument("--results", type=Path, default=RESULTS, help="results folder (default: results)")
    rep = sub.add_parser("report", help="regenerate reports/ from saved results")
    rep.add_argument("--level", choices=LEVELS, default="quick")
    rep.add_argument("--results", type=Path, default=RESULTS)
    rep.add_argument("--out", type=Path, default=Path("reports"))
    return p


def run_scene(name: str, level: str, *, data: Path | None, options: dict, solver: str,
              results: Path) -> SceneResult:
    """Run one scene and write its summary; returns the result."""
    scenes = available()
    if name not in scenes:
        known = ", ".join(scenes) or "none"
        raise InputError(f"unknown scene '{name}' (known: {known})")
    if data is not None and not data.is_file():
        raise InputError("data file not found", path=str(data))
    out_dir = results / name / level
    out_dir.mkdir(parents=True, exist_ok=True)
    ctx = RunContext(level=level, out_dir=out_dir, data_path=data, options=options, solver=solver)
    t0 = time.perf_counter()
    result: SceneResult = scenes[name].run(ctx)
    result.notes.append(f"scene wall time {time.perf_counter() - t0:.1f} s")
    write_summary(out_dir / "summary.json", result.to_dict())
    return result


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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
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
        names = list(available()) if args.scene == "all" else [args.scene]
        failed = 0
        for name in names:
            res = run_scene(name, args.level, data=args.data, options=options,
                            solver=args.solver, results=args.results)
            failed += not res.passed
            if args.json:
                print(json.dumps(res.to_dict()))
            else:
                _print_human(res)
        if args.scene == "all":
            from verification.cost import run_cost
            from verification.report import write_report

            run_cost(args.level, args.results)

            print(f"report written: {write_report(args.results, args.level, Path('reports'))}")
        return 1 if failed else 0
    except InputError as exc:
        print(f"verification: error: {exc}", file=sys.stderr)
        return 2
    except FloatingPointError as exc:  # a diverged solve: say so in one line, keep what finished
        print(f"verification: error: {exc}; finished scenes are kept under results/", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("verification: interrupted; finished scenes are kept under results/", file=sys.stderr)
        return 130
