"""The report: regenerated from saved results (``results/SCENE/LEVEL/summary.json``) alone.

Writes ``reports/index.html`` and its Markdown twin ``reports/REPORT.md`` (``index_full.html`` and
``REPORT_full.md`` for ``--level full``), with the figures each scene saved copied under
``reports/figures/LEVEL/``. Every number in the report is read from a
summary file, whose path is printed next to it.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import os
import platform
import shutil
from pathlib import Path
from typing import Any

from verification.registry import SCENES


def environment() -> dict[str, str]:
    """Machine, versions and threads for the report's header."""
    info = {
        "date": _dt.datetime.now().strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.node()} ({platform.machine()}, {os.cpu_count()} cores)",
        "python": platform.python_version(),
    }
    try:
        info["debian"] = Path("/etc/debian_version").read_text().strip()
    except OSError:
        pass
    for mod in ("dolfinx", "numba", "numpy", "scipy", "gmsh"):
        try:
            info[mod] = __import__(mod).__version__
        except Exception:  # a missing optional package is reported, not fatal
            info[mod] = "not available"
    try:
        import numba

        info["threads (this report's process; each scene's own in its row)"] = str(numba.get_num_threads())
    except Exception:
        pass
    return info


def load_results(results: Path, level: str) -> list[tuple[Path, dict[str, Any]]]:
    """(summary path, summary) for every scene that has a result at ``level``, suite order."""
    out = []
    for name in SCENES:
        path = results / name / level / "summary.json"
        if path.is_file():
            out.append((path, json.loads(path.read_text())))
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _scene_markdown(path: Path, s: dict[str, Any], figs: list[str]) -> list[str]:
    verdict = "PASSED" if s["passed"] else "FAILED"
    lines = [f"## {s['scene']} — {verdict}", "", f"Source: `{path}`", ""]
    lines += ["| metric | value | limit | ok | why this limit |", "|---|---|---|---|---|"]
    for name, t in s.get("tolerances", {}).items():
        lines.append(f"| {name} | {_fmt(s['metrics'].get(name))} | {t['limit']:g} | "
                     f"{'yes' if t['ok'] else '**no**'} | {t['reason']} |")
    other = {k: v for k, v in s["metrics"].items() if k not in s.get("tolerances", {})}
    for k, v in other.items():
        if not isinstance(v, (dict, list)):
            lines.append(f"| {k} | {_fmt(v)} | | | |")
    lines += ["", "| method | wall s | particles | bonds | steps | dofs |", "|---|---|---|---|---|---|"]
    for m, st in s["methods"].items():
        lines.append(f"| {m} | {_fmt(st.get('wall_s'))} | {st.get('particles', '')} | "
                     f"{st.get('bonds', '')} | {st.get('steps', '')} | {st.get('dofs', '')} |")
    if s.get("convergence"):
        keys = list(dict.fromkeys(k for row in s["convergence"] for k in row))  # every row's keys
        lines += ["", "Convergence / speed against error:", "",
                  "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        for row in s["convergence"]:
            lines.append("| " + " | ".join(_fmt(row.get(k)) for k in keys) + " |")
    for n in s.get("notes", []):
        lines.append(f"- {n}")
    lines.append("")
    for f in figs:
        lines += [f"![{Path(f).stem}]({f})", ""]
    return lines


def report_names(level: str) -> tuple[str, str]:
    """(Markdown, HTML) file names of a level's report: REPORT.md and index.html for the main
    job's quick level, REPORT_LEVEL.md and index_LEVEL.html for the others (a full run does not
    overwrite the quick report)."""
    return ("REPORT.md", "index.html") if level == "quick" else (f"REPORT_{level}.md", f"index_{level}.html")


def write_report(results: Path, level: str, out: Path) -> Path:
    """Write the level's report (:func:`report_names`) into ``out`` from the saved results;
    returns the HTML path."""
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures" / level
    fig_dir.mkdir(parents=True, exist_ok=True)
    env = environment()
    entries = load_results(results, level)
    md = [f"# DC-DLSM verification report ({level})", ""]
    md += ["| | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in env.items()] + [""]
    md += ["| scene | verdict | DLSM wall s | FEM wall s | threads | run at |", "|---|---|---|---|---|---|"]
    for _, s in entries:
        d, f = s["methods"].get("dlsm", {}), s["methods"].get("fem", {})
        when = s.get("run", {})
        md.append(f"| {s['scene']} | {'PASSED' if s['passed'] else '**FAILED**'} | "
                  f"{_fmt(d.get('wall_s', ''))} | {_fmt(f.get('wall_s', ''))} | "
                  f"{s.get('threads', 'not recorded')} | {when.get('finished', 'not recorded')} |")
    missing = [n for n in SCENES if n not in {s['scene'] for _, s in entries}]
    if missing:
        md += ["", f"No results at this level for: {', '.join(missing)}."]
    md.append("")
    md += _orders_markdown(entries)
    for path, s in entries:
        figs = []
        for f in s.get("files", []):
            src = path.parent / f
            if src.suffix == ".png" and src.is_file():
                stem = s["scene"].replace("-", "_")
                dst = fig_dir / (src.name if src.name.startswith(stem) else f"{stem}_{src.name}")
                shutil.copyfile(src, dst)
                figs.append(str(dst.relative_to(out)))
        md += _scene_markdown(path, s, figs)
    md += _cost_markdown(results, level, fig_dir, out)
    md_name, html_name = report_names(level)
    (out / md_name).write_text("\n".join(md) + "\n")
    html_path = out / html_name
    html_path.write_text(markdown_to_html("\n".join(md)))
    return html_path


def _orders_markdown(entries: list[tuple[Path, dict[str, Any]]]) -> list[str]:
    """One table of the scenes' size studies (verification.convergence.size_studies): per scene,
    DLSM solver and error, the sizes, the errors and the observed order."""
    from verification.convergence import size_studies
    from verification.registry import available

    modules = available()
    lines = ["## convergence: observed orders", "",
             "Least-squares slope of log(error) against log(particle size) over each scene's size "
             "study (coarse to fine).", "",
             "| scene | solver | error | sizes (m) | errors (%) | observed order | note |",
             "|---|---|---|---|---|---|---|"]
    found = False
    for _, s in entries:
        mod = modules.get(s["scene"])
        errors = getattr(mod, "CONVERGENCE_ERRORS", None)
        if not errors or not s.get("convergence"):
            continue
        for st in size_studies(s["convergence"], errors):
            found = True
            lines.append(f"| {s['scene']} | {st['method'].removeprefix('dlsm-')} | {st['error']} | "
                         + ", ".join(f"{h:.4g}" for h in st["sizes_m"]) + " | "
                         + ", ".join(f"{100 * e:.3g}" for e in st["errors"]) + " | "
                         + f"{st['observed_order']:.2f} | {getattr(mod, 'CONVERGENCE_NOTE', '')} |")
    if not found:
        return lines[:2] + ["No size study at this level.", ""]
    return lines + [""]


def _cost_markdown(results: Path, level: str, fig_dir: Path, out: Path) -> list[str]:
    """The cost-growth section (verification.cost), if it was measured."""
    path = results / "cost" / level / "cost.json"
    if not path.is_file():
        return ["## cost growth", "", "Not measured at this level (python -m verification run all).", ""]
    c = json.loads(path.read_text())
    lines = ["## cost growth", "", f"Source: `{path}` ({c.get('threads')} numba threads)", "",
             "| particles | bonds | DC-DLSM step (s) | bond updates / s |", "|---|---|---|---|"]
    for r in c["step"]:
        lines.append(f"| {r['particles']} | {r['bonds']} | {r['step_s']:.4g} | {r['bond_updates_per_s']:.3g} |")
    lines += ["", f"Time per step grows as N^{c['step_exponent']:.2f}."]
    for m, s in c.get("solve", {}).items():
        lines.append(f"Patch time to solution ({m}) grows as N^{s['exponent']:.2f}.")
    lines += _weak_scaling_markdown(c["step"][-1], c.get("threads"))
    src = path.parent / "cost.png"
    if src.is_file():
        dst = fig_dir / "cost.png"
        shutil.copyfile(src, dst)
        lines += ["", f"![cost]({dst.relative_to(out)})"]
    return lines + [""]


def _weak_scaling_markdown(largest: dict, threads) -> list[str]:
    """The distributed explicit step's weak-scaling model (dlsm.solvers.distributed.weak_scaling)
    from the largest cube's measured step time per particle."""
    from dlsm.solvers import distributed as d

    per_particle = largest["step_s"] / largest["particles"]
    lines = ["", "### weak scaling of the distributed explicit step (model)", "",
             f"Each rank owns a cube of m^3 particles inside the process grid and holds "
             f"{d.GHOST_LAYERS} ghost layers ((m + {2 * d.GHOST_LAYERS})^3 - m^3 ghosts), "
             f"receiving {d.WIDTH} doubles per ghost every step in {d.NEIGHBOURS} messages "
             f"(dlsm.solvers.distributed), and {d.REDUCTIONS_PER_CHECK} allreduces every "
             "check interval (50 steps). Compute: the measured step above, "
             f"{per_particle:.3g} s per particle ({largest['particles']} particles, {threads} "
             f"threads); network: {d.LATENCY_S * 1e6:g} us per message, "
             f"{d.BANDWIDTH_B_S / 1e9:g} GB/s (commodity 10 Gb/s class, pessimistic).", "",
             "| ranks | particles / rank | ghosts / rank | halo MB / step | compute (ms) | "
             "exchange (ms) | reductions (us) | efficiency |", "|---|---|---|---|---|---|---|---|"]
    for ppr in (100_000, 1_000_000):
        for ranks in (64, 256, 1024):
            r = d.weak_scaling(per_particle, ppr, ranks)
            lines.append(f"| {ranks} | {r['particles_per_rank']} | {r['ghosts_per_rank']} | "
                         f"{r['halo_bytes_per_step'] / 1e6:.3g} | {r['compute_s'] * 1e3:.4g} | "
                         f"{r['exchange_s'] * 1e3:.3g} | {r['reduction_s'] * 1e6:.3g} | "
                         f"{100 * r['efficiency']:.1f} % |")
    return lines


def markdown_to_html(md: str) -> str:
    """The small Markdown subset the report uses (headings, tables, images, bullets)."""
    body, in_table = [], False
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if all(set(c) <= {"-"} for c in cells):
                continue
            if not in_table:
                body.append("<table>")
                in_table = True
            body.append("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("# "):
            body.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line.startswith("## "):
            body.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("!["):
            src = line[line.index("(") + 1:-1]
            body.append(f'<p><img src="{html.escape(src)}" style="max-width:900px"></p>')
        elif line.startswith("- "):
            body.append(f"<li>{_inline(line[2:])}</li>")
        elif line.strip():
            body.append(f"<p>{_inline(line)}</p>")
    if in_table:
        body.append("</table>")
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto}"
             "table{border-collapse:collapse;margin:1em 0}td{border:1px solid #ccc;padding:2px 8px}")
    return f"<!doctype html><html><head><meta charset='utf-8'><title>DC-DLSM report</title><style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"


def _inline(text: str) -> str:
    t = html.escape(text)
    while "**" in t:
        t = t.replace("**", "<b>", 1).replace("**", "</b>", 1)
    while t.count("`") >= 2:
        t = t.replace("`", "<code>", 1).replace("`", "</code>", 1)
    return t
