"""Triaxial test data: the CSV format, its reader (with validation) and writer.

Format (long, one row per measured point, tests one after the other)::

    # comment lines start with '#', blank lines are ignored
    test_id,sigma3_kpa,eps_axial,q_kpa,eps_vol
    T300,300,0.0,0.0,0.0
    ...

* ``sigma3_kpa``: confining pressure, kPa, > 0 (compression positive);
* ``eps_axial``: axial strain, fraction (or percent with ``strain_unit="percent"``),
  compression positive, strictly increasing within a test;
* ``q_kpa``: deviatoric stress sigma1 - sigma3, kPa;
* ``eps_vol``: volumetric strain, same unit as eps_axial, > 0 in contraction.

Columns may come in any order. Every problem raises :class:`dlsm.errors.InputError` with a
one-line message ``FILE:LINE: what was wrong`` (``FILE: ...`` for problems of the whole file).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dlsm.errors import InputError

COLUMNS = ("test_id", "sigma3_kpa", "eps_axial", "q_kpa", "eps_vol")
NUMERIC = COLUMNS[1:]
MIN_POINTS = 6  # per test: the hyperbola has up to 3 parameters, the Poisson line 2
MIN_PRESSURES = 3  # the paper: more than two tests (K, n, c, phi, G, F from straight lines)
SIGMA3_TOL = 0.03  # relative spread of sigma3 allowed within one test (and to call two tests "same pressure")


@dataclass
class TriaxialTest:
    """One drained triaxial test (kPa, strain fractions, compression positive)."""

    test_id: str
    sigma3_kpa: float  # mean of the rows
    eps_axial: np.ndarray
    q_kpa: np.ndarray
    eps_vol: np.ndarray
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # source line numbers


def _fail(path: str, line: int | None, msg: str) -> InputError:
    return InputError(msg, path=path, line=line)


def read_triaxial_csv(path: str | Path, strain_unit: str = "fraction") -> list[TriaxialTest]:
    """Read and validate a triaxial CSV file; returns the tests in file order.

    strain_unit: "fraction" or "percent" (strains divided by 100 on reading).
    """
    p = str(path)
    if strain_unit not in ("fraction", "percent"):
        raise InputError(f"--strain-unit must be 'fraction' or 'percent', not {strain_unit!r}")
    scale = 0.01 if strain_unit == "percent" else 1.0
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise _fail(p, None, f"cannot read file ({reason})") from None

    header: list[str] | None = None
    header_line = 0
    idx: dict[str, int] = {}
    rows: list[tuple[int, str, float, float, float, float]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        fields = [f.strip() for f in s.split(",")]
        if header is None:
            header, header_line = fields, lineno
            unknown = [f for f in fields if f not in COLUMNS]
            missing = [c for c in COLUMNS if c not in fields]
            if unknown:
                raise _fail(p, lineno, f"unknown column(s) {', '.join(repr(u) for u in unknown)}; "
                            f"the header must be {','.join(COLUMNS)}")
            if missing:
                raise _fail(p, lineno, f"missing column(s) {', '.join(missing)}; "
                            f"the header must be {','.join(COLUMNS)}")
            if len(set(fields)) != len(fields):
                raise _fail(p, lineno, "duplicate column names in the header")
            idx = {c: fields.index(c) for c in COLUMNS}
            continue
        if len(fields) != len(header):
            raise _fail(p, lineno, f"expected {len(header)} comma-separated values, found {len(fields)}")
        tid = fields[idx["test_id"]]
        if not tid:
            raise _fail(p, lineno, "empty test_id")
        vals = []
        for c in NUMERIC:
            tok = fields[idx[c]]
            try:
                v = float(tok)
            except ValueError:
                raise _fail(p, lineno, f"column {c}: {tok!r} is not a number") from None
            if not math.isfinite(v):
                raise _fail(p, lineno, f"column {c}: {tok!r} is not a finite number")
            vals.append(v)
        s3, ea, q, ev = vals
        if s3 <= 0:
            raise _fail(p, lineno, f"sigma3_kpa must be > 0 (compression positive), found {fields[idx['sigma3_kpa']]}")
        rows.append((lineno, tid, s3, ea * scale, q, ev * scale))

    if header is None:
        raise _fail(p, None, f"no header line; expected {','.join(COLUMNS)}")
    if not rows:
        raise _fail(p, header_line, "no data rows after the header")

    # group into contiguous tests
    tests: list[TriaxialTest] = []
    seen: set[str] = set()
    start = 0
    for i in range(1, len(rows) + 1):
        if i == len(rows) or rows[i][1] != rows[start][1]:
            tid = rows[start][1]
            if tid in seen:
                raise _fail(p, rows[start][0], f"rows of test {tid!r} are not contiguous")
            seen.add(tid)
            tests.append(_make_test(p, rows[start:i], strain_unit))
            start = i

    levels: list[float] = []
    for t in tests:
        if not any(abs(t.sigma3_kpa - l) <= SIGMA3_TOL * l for l in levels):
            levels.append(t.sigma3_kpa)
    if len(levels) < MIN_PRESSURES:
        got = ", ".join(f"{l:g}" for l in sorted(levels))
        raise _fail(p, None, f"only {len(levels)} confining pressure(s) ({got} kPa); "
                    f"the fit needs tests at {MIN_PRESSURES} or more")
    return tests


def _make_test(p: str, rows: list, strain_unit: str) -> TriaxialTest:
    lines = np.array([r[0] for r in rows], dtype=int)
    tid = rows[0][1]
    s3 = np.array([r[2] for r in rows])
    ea = np.array([r[3] for r in rows])
    q = np.array([r[4] for r in rows])
    ev = np.array([r[5] for r in rows])
    if len(rows) < MIN_POINTS:
        raise _fail(p, int(lines[0]), f"test {tid!r} has {len(rows)} points; at least {MIN_POINTS} are needed")
    ref = float(np.median(s3))
    bad = np.nonzero(np.abs(s3 - ref) > SIGMA3_TOL * ref)[0]
    if bad.size:
        k = int(bad[0])
        raise _fail(p, int(lines[k]), f"sigma3_kpa of test {tid!r} varies by more than "
                    f"{100 * SIGMA3_TOL:g} % ({s3[k]:g} vs median {ref:g} kPa)")
    d = np.diff(ea)
    bad = np.nonzero(d <= 0)[0]
    if bad.size:
        k = int(bad[0]) + 1
        raise _fail(p, int(lines[k]), f"eps_axial of test {tid!r} does not increase "
                    f"({ea[k]:g} after {ea[k - 1]:g})")
    if strain_unit == "fraction" and max(np.max(np.abs(ea)), np.max(np.abs(ev))) > 1.0:
        k = int(np.argmax(np.maximum(np.abs(ea), np.abs(ev))))
        raise _fail(p, int(lines[k]), f"strain {max(abs(ea[k]), abs(ev[k])):g} > 1 in test {tid!r}: "
                    "strains must be fractions (use --strain-unit percent for percent)")
    return TriaxialTest(tid, float(np.mean(s3)), ea, q, ev, lines)


def write_triaxial_csv(path: str | Path, tests: list[TriaxialTest], comment: str = "") -> None:
    """Write tests in the project's CSV format (strains as fractions); ``comment`` lines get '# '."""
    out = []
    for c in comment.splitlines():
        out.append(f"# {c}".rstrip())
    out.append(",".join(COLUMNS))
    for t in tests:
        for e, q, v in zip(t.eps_axial, t.q_kpa, t.eps_vol):
            out.append(f"{t.test_id},{t.sigma3_kpa:.6g},{e:.6e},{q:.6e},{v:.6e}")
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")
