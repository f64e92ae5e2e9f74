"""``dlsm run PROBLEM.toml``: a user's problem by the DLSM and, with ``--fem``, by the FEM
reference, compared on the problem's monitoring lines.

Writes under ``-o DIR`` (default ``results/NAME/LEVEL``) only: ``summary.json`` (sizes, cost,
convergence, per-line peaks and, with --fem, the comparison), ``curves.csv`` (per increment:
the measured groups' mean displacement and reaction), ``lines.csv`` (the lines' rows, DLSM and
FEM), ``line_NAME.png`` per line, ``load_displacement.png`` (prescribed-displacement groups),
``state.vtu`` (the lattice for ParaView) and ``report.md`` / ``report.html``.

Comparison (docs/problem_files.md): the FEM is sampled where the DLSM rows are read (their
tributary centroids); per line, the relative error of the peak displacement magnitude and
the RMS of the displacement difference over the rows, both relative to the FEM's peak
magnitude on that line. A fracture problem is compared after its loading's first increment
(the FEM has no fracture: before the first break the two solve the same continuum).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from dlsm.errors import InputError
from dlsm.io import atomic_write, jsonable, run_summary, write_summary
from dlsm.layout import mpi_rank_and_size
from dlsm.solvers.distributed import write_state
from dlsm.problem.read import read_problem
from dlsm.problem.spec import LEVELS
from dlsm.solvers.solve import SOLVERS


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM.toml", help="the problem file (docs/problem_files.md)")
    p.add_argument("--solver", choices=SOLVERS, default="implicit",
                   help="DLSM solver (default implicit: tangent solves; explicit: damped relaxation)")
    p.add_argument("--fem", action="store_true", help="also solve by the FEM reference and compare")
    p.add_argument("--level", choices=LEVELS, default="quick", help="sizes from the file's [sizes]")
    p.add_argument("-o", "--output", metavar="DIR", help="output folder (default results/NAME/LEVEL)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def compare_lines(dl: dict, fem) -> dict:
    """Per line: the FEM at the DLSM rows and the two relative errors (module docstring)."""
    from reference_fem.sampling import eval_function

    res = fem.result
    pa = fem.mesh.plane_axis
    out = {}
    for name, rows in dl.items():
        x = rows["x"].copy()
        if pa is not None:  # a slice: the FEM's own mid-plane (its thickness is one element)
            x[:, pa] = 0.5 * float(fem.mesh.meta.get("thickness_m", 0.0))
        u_fe = eval_function(res.fm, res.u, x)
        ok = np.all(np.isfinite(u_fe), axis=1)
        if not np.any(ok):
            continue
        a, b = rows["u"][ok], u_fe[ok]
        peak = float(np.max(np.linalg.norm(b, axis=1)))
        if peak <= 0.0:
            continue
        out[name] = {
            "fem_u_m": u_fe,
            "peak_rel_error": float(abs(np.max(np.linalg.norm(a, axis=1)) - peak) / peak),
            "rms_rel": float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))) / peak),
            "dlsm_peak_m": float(np.max(np.linalg.norm(a, axis=1))), "fem_peak_m": peak,
            "rows_outside_solid": int(np.count_nonzero(~ok)),
        }
    return out


def _write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    def w(tmp):
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            wr = csv.writer(fh)
            wr.writerow(header)
            wr.writerows(rows)

    atomic_write(path, w)


def _curves(run) -> tuple[list[str], list[list]]:
    h = run.history
    header = ["increment", "label", "converged", "broken_bonds"]
    for s in run.measured:
        header += [f"{s}_u{c}_m" for c in "xyz"] + [f"{s}_reaction_{c}_n" for c in "xyz"]
    rows = []
    for k, label in enumerate(h.label):
        row = [k + 1, label, h.converged[k], h.broken[k]]
        for s in run.measured:
            row += list(np.asarray(h.mean_u[s][k])) + list(np.asarray(h.reaction[s][k]))
        rows.append(row)
    return header, rows


def _plots(out: Path, run, cmp: dict, fem) -> list[str]:
    from verification.plots import line_plot

    files = []
    lines = run.first_lines if (fem is not None and fem.first_increment_only) else run.lines
    for name, rows in lines.items():
        comp = int(np.argmax(np.max(np.abs(rows["u"]), axis=0)))
        series = [{"x": rows["s"], "y": rows["u"][:, comp] * 1e3, "fmt": "o-", "label": "DLSM"}]
        if name in cmp:
            series.append({"x": rows["s"], "y": cmp[name]["fem_u_m"][:, comp] * 1e3, "fmt": "k-",
                           "label": "FEM"})
        fn = f"line_{name}.png"
        line_plot(out / fn, series, f"distance along {name} (m)", f"u_{'xyz'[comp]} (mm)",
                  f"{run.problem.name}: u_{'xyz'[comp]} along {name}")
        files.append(fn)
    h = run.history
    for r in run.problem.restraints:
        for c in r.displacement_m:
            u = np.array([m[c] for m in h.mean_u[r.group]]) * 1e3
            f = np.array([f[c] for f in h.reaction[r.group]]) / 1e3
            fn = f"load_displacement_{r.group}_{'xyz'[c]}.png"
            line_plot(out / fn, [{"x": np.abs(u), "y": np.abs(f), "fmt": "o-", "label": "DLSM"}],
                      f"|u_{'xyz'[c]}| of {r.group} (mm)", "|reaction| (kN)",
                      f"{run.problem.name}: load against displacement of {r.group}")
            files.append(fn)
    return files


def _page(out: Path, summary: dict, files: list[str]) -> None:
    from verification.report import markdown_to_html

    s = summary
    md = [f"# {s['problem']}: DLSM" + (" and FEM" if s.get("fem") else ""), "",
          s.get("description", ""), "",
          f"- level `{s['level']}`, solver `{s['solver']}`: {s['dlsm']['particles']} particles, "
          f"{s['dlsm']['bonds']} bonds, {s['dlsm']['wall_s']:.1f} s, converged {s['dlsm']['converged']}, "
          f"broken bonds {s['dlsm']['broken_bonds']}"]
    if s.get("fem"):
        md.append(f"- FEM P{s['fem']['degree']}: {s['fem']['dofs']} unknowns, {s['fem']['wall_s']:.1f} s"
                  + (" (loading's first increment, linear elastic: the comparison before any bond "
                     "breaks)" if s["fem"]["first_increment_only"] else ""))
        md += ["", "## DLSM against FEM", "",
               "| line | DLSM peak (mm) | FEM peak (mm) | peak rel. error | RMS rel. |", "|---|---|---|---|---|"]
        for name, c in s["comparison"].items():
            md.append(f"| {name} | {c['dlsm_peak_m'] * 1e3:.3f} | {c['fem_peak_m'] * 1e3:.3f} | "
                      f"{100 * c['peak_rel_error']:.2f} % | {100 * c['rms_rel']:.2f} % |")
    md += ["", "## Plots", ""] + [f"![{f}]({f})" for f in files if f.endswith(".png")]
    md += ["", "Files: " + ", ".join(f"`{f}`" for f in files)]
    text = "\n".join(md) + "\n"
    atomic_write(out / "report.md", lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    html = markdown_to_html(text)
    atomic_write(out / "report.html", lambda tmp: Path(tmp).write_text(html, encoding="utf-8"))


def run_run(args: argparse.Namespace) -> int:
    from dlsm.problem import lattice_run

    t0 = time.perf_counter()
    problem = read_problem(args.problem)
    out = Path(args.output) if args.output else Path("results") / problem.name / args.level
    out.mkdir(parents=True, exist_ok=True)
    if not out.is_dir():
        raise InputError(f"-o {out}: not a folder")
    rank, _ = mpi_rank_and_size()
    run = lattice_run.run(problem, args.level, args.solver, progress=not args.no_progress)
    fem, cmp = None, {}
    if args.fem:  # under mpirun the FEM and its sampling are collective: every rank runs them
        from reference_fem import problem as fem_problem

        fem = fem_problem.run(problem, args.level)
        cmp = compare_lines(run.first_lines if fem.first_increment_only else run.lines, fem)
    st = run.state
    engine = run_summary(st, run.history)  # collective: counts over the ranks
    state_file = write_state(out / "state.vtu", st).name  # under mpirun state.pvtu and pieces
    if rank != 0:  # rank 0 writes the rest (the read-outs are every rank's)
        return 0 if all(run.history.converged) else 1
    files = ["summary.json", "curves.csv", "lines.csv", state_file, "report.md", "report.html"]
    header, rows = _curves(run)
    _write_csv(out / "curves.csv", header, rows)
    lrows = []
    for name, r in run.lines.items():
        for k in range(r["s"].size):
            fe = cmp[name]["fem_u_m"][k] if name in cmp and not fem.first_increment_only else [np.nan] * 3
            lrows.append([name, r["s"][k], *r["x"][k], *r["u"][k], *fe])
    _write_csv(out / "lines.csv", ["line", "s_m", "x_m", "y_m", "z_m", "dlsm_ux_m", "dlsm_uy_m",
                                   "dlsm_uz_m", "fem_ux_m", "fem_uy_m", "fem_uz_m"], lrows)
    files += _plots(out, run, cmp, fem)
    summary = {
        "problem": problem.name, "description": problem.description, "file": str(problem.source),
        "level": args.level, "solver": args.solver,
        "particle_size_m": problem.sizes.particle_m[args.level],
        "materials": [{"groups": list(m.groups), "model": type(m.material).__name__,
                       "source": m.source, "density_kg_m3": m.density_kg_m3,
                       "un_star_m": m.un_star_m} for m in problem.materials],
        "dlsm": {"particles": engine["particles"], "bonds": engine["bonds"], "wall_s": run.wall_s,
                 "converged": bool(all(run.history.converged)),
                 "broken_bonds": engine["broken_bonds"],
                 "increments": len(run.history.label),
                 "line_peak_m": {n: float(np.max(np.linalg.norm(r["u"], axis=1))) for n, r in run.lines.items()},
                 "points_u_m": {n: v.tolist() for n, v in run.points.items()}},
        "engine": engine,
        "files": files,
    }
    if fem is not None:
        summary["fem"] = {"dofs": fem.result.dofs, "degree": problem.sizes.fem_degree[args.level],
                          "wall_s": fem.wall_s, "first_increment_only": fem.first_increment_only,
                          "mesh_size_m": problem.sizes.mesh_m[args.level]}
        summary["comparison"] = {n: {k: v for k, v in c.items() if k != "fem_u_m"} for n, c in cmp.items()}
    summary["wall_s"] = time.perf_counter() - t0
    _page(out, jsonable(summary), files)
    write_summary(out / "summary.json", summary)
    print(f"{problem.name} ({args.level}, {args.solver}): {engine['particles']} particles, "
          f"{run.wall_s:.1f} s" + (f"; FEM {fem.result.dofs} unknowns, {fem.wall_s:.1f} s" if fem else ""))
    for name, c in summary.get("comparison", {}).items():
        print(f"  {name}: peak {c['dlsm_peak_m'] * 1e3:.3f} mm (FEM {c['fem_peak_m'] * 1e3:.3f}), "
              f"peak error {100 * c['peak_rel_error']:.2f} %, RMS {100 * c['rms_rel']:.2f} %")
    print(f"results in {out}/ (report.html)")
    return 0 if all(run.history.converged) else 1


