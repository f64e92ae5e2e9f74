"""Triaxial test data: the CSV format, its reader (with validation) and writer.

Format (long, one row per measured point, tests one after the other)::

    # comment lines start with '#', blank lines are ignored
    test_id,sigma3_kpa,eps_axial,q_kpa,eps_vol
    T300,300,0.0,0.0,0.0
    ...

* ``sigma3_kpa``: confining pressure, kPa, > 0 (compression positive);
* ``eps_axial``: axial strain, fraction (or percent with ``strain_unit="percent"``),
  compression positive, increasing within a test (see *jitter* below);
* ``q_kpa``: deviatoric stress sigma1 - sigma3, kPa;
* ``eps_vol``: volumetric strain, same unit as eps_axial, > 0 in contraction.

Columns may come in any order; fields may be double-quoted (CSV quoting). Lab exports with other
headers are read through ``columns``, a mapping from the names above to the file's headers
(:func:`parse_column_map` reads the ``--columns`` option); with a mapping, columns the file has
beyond the five are ignored, without one they are refused (a misspelt header is caught).

*Jitter.* A logger records the axial strain with a resolution: readings taken while the strain
hardly moves step back by a few 1e-6 now and then. Within a test a reading whose eps_axial lies
at most ``strain_jitter`` (fraction, default :data:`STRAIN_JITTER`) below the largest strain read
before it is dropped, with one warning per test; a larger back-step is real unloading (an
unload-reload loop, a platen lifted) and is refused. The tolerance is absolute, not a fraction of
the test's strain range, because the jitter comes from the instrument (1 um of LVDT resolution
over a 100 mm specimen is 1e-5), not from how far the test was taken: a relative rule would
refuse 1e-6 of jitter on a test stopped at 1 % strain and pass 1e-4 of unloading on one taken
to 20 %.

*Start offset of q.* A first reading with q != 0 is kept as measured by default (``q_zero="keep"``):
a seating load means the specimen was already on its curve when the strain was zeroed, and the
fit's start offset (:mod:`dlsm.material.calibration`, a negative eps0) shifts the hyperbola along
the strain axis to pass through it. ``q_zero="first"`` subtracts each test's first q reading
instead, for a load cell not zeroed before shearing (all q shifted by a constant), where
shifting the strain would bias E_i.

Every problem raises :class:`dlsm.errors.InputError` with a one-line message ``FILE:LINE: what
was wrong`` (``FILE: ...`` for problems of the whole file).
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dlsm.errors import InputError

COLUMNS = ("test_id", "sigma3_kpa", "eps_axial", "q_kpa", "eps_vol")
NUMERIC = COLUMNS[1:]
MIN_POINTS = 6  # per test: the hyperbola has up to 3 parameters, the Poisson line 2
MIN_PRESSURES = 3  # the paper: more than two tests (K, n, c, phi, G, F from straight lines)
SIGMA3_TOL = 0.03  # relative spread of sigma3 allowed within one test (and to call two tests "same pressure")
STRAIN_JITTER = 1e-5  # largest axial-strain back-step (fraction) dropped as measurement jitter (module docstring)
STRAIN_JITTER_MAX = 1e-3  # a back-step of 0.1 % strain is an unload-reload loop, never jitter
Q_ZERO = ("keep", "first")  # q as measured, or less each test's first reading (module docstring)
# read_triaxial_csv's reading options when none is given (as reader_options returns them)
READER_DEFAULTS = {"strain_unit": "fraction", "columns": None, "strain_jitter": STRAIN_JITTER,
                   "q_zero": "keep"}
_LISTED_LINES = 5  # dropped lines named in a warning


@dataclass
class TriaxialTest:
    """One drained triaxial test (kPa, strain fractions, compression positive)."""

    test_id: str
    sigma3_kpa: float  # mean of the rows
    eps_axial: np.ndarray
    q_kpa: np.ndarray
    eps_vol: np.ndarray
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # source line numbers
    dropped_lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # jitter rows left out


def _fail(path: str, line: int | None, msg: str) -> InputError:
    return InputError(msg, path=path, line=line)


def _stderr_warning(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr)


def parse_column_map(text: str) -> dict[str, str]:
    """``NAME=HEADER[,NAME=HEADER...]`` (the ``--columns`` option) as a dict NAME -> HEADER.

    NAME is one of :data:`COLUMNS`; HEADER is the file's header for it, double-quoted where it
    holds a comma (``eps_axial="Axial strain, %"``); spaces around either are ignored.
    """
    out: dict[str, str] = {}
    i, n = 0, len(text)
    while i < n:
        j = text.find("=", i)
        if j < 0:
            raise InputError(f"--columns: {text[i:].strip()!r} is not NAME=HEADER")
        name = text[i:j].strip()
        i = j + 1
        if i < n and text[i] == '"':
            k = text.find('"', i + 1)
            if k < 0:
                raise InputError(f"--columns: unclosed quote in the header for {name!r}")
            header = text[i + 1:k]
            i = k + 1
            if i < n and text[i] != ",":
                raise InputError(f"--columns: expected ',' after the quoted header for {name!r}")
        else:
            k = text.find(",", i)
            k = n if k < 0 else k
            header = text[i:k].strip()
            i = k
        i += 1  # the comma
        if name not in COLUMNS:
            raise InputError(f"--columns: {name!r} is not a column name; the names are {','.join(COLUMNS)}")
        if not header:
            raise InputError(f"--columns: empty header for {name}")
        if not header.isprintable():  # a header is one line of the file
            raise InputError(f"--columns: the header for {name}, {header!r}, holds a line break "
                             "or control character")
        if name in out and out[name] != header:
            raise InputError(f"--columns: {name} is mapped twice ({out[name]!r} and {header!r})")
        out[name] = header
    return out


def _check_columns(columns: Mapping[str, str]) -> dict[str, str]:
    cols = dict(columns)
    for name, header in cols.items():
        if name not in COLUMNS:
            raise InputError(f"--columns: {name!r} is not a column name; the names are {','.join(COLUMNS)}")
        if not isinstance(header, str) or not header.strip():
            raise InputError(f"--columns: empty header for {name}")
    used = [cols.get(c, c) for c in COLUMNS]
    for c, h in zip(COLUMNS, used):
        if used.count(h) > 1:
            others = [o for o, g in zip(COLUMNS, used) if g == h]
            raise InputError(f"--columns: header {h!r} is given to {' and '.join(others)}")
    return {c: cols.get(c, c).strip() for c in COLUMNS}


def _split(line: str) -> list[str]:
    return [f.strip() for f in next(csv.reader([line], skipinitialspace=True))]


def add_reader_arguments(p) -> None:
    """The reader's options on an argparse parser (``dlsm fit`` and ``verification run --data``);
    :func:`reader_options` turns the parsed values into read_triaxial_csv's keywords."""
    p.add_argument("--strain-unit", choices=("fraction", "percent"), default="fraction",
                   help="unit of eps_axial and eps_vol in the file (default fraction)")
    p.add_argument("--columns", action="append", metavar="NAME=HEADER,...",
                   help="read other headers: e.g. eps_axial=\"Axial strain (%%)\",q_kpa=q (NAME one of "
                        "test_id, sigma3_kpa, eps_axial, q_kpa, eps_vol; other columns of the file are then "
                        "ignored; may be repeated)")
    p.add_argument("--strain-jitter", type=float, default=STRAIN_JITTER, metavar="TOL",
                   help=f"axial-strain back-steps up to TOL (fraction) are dropped as logger jitter, "
                        f"larger ones refused as unloading (default {STRAIN_JITTER:g}; 0: every reading must increase)")
    p.add_argument("--q-zero", choices=Q_ZERO, default="keep",
                   help="keep: q as measured, a seating load at the first reading is taken up by the fit's "
                        "start offset (default); first: subtract each test's first q reading (a load cell "
                        "not zeroed before shearing)")


def reader_options(args) -> dict:
    """read_triaxial_csv's keywords from the options of :func:`add_reader_arguments` (the
    --columns occurrences merged into one mapping, None when absent)."""
    columns = None
    if args.columns:
        columns = {}
        for text in args.columns:
            for name, header in parse_column_map(text).items():
                if columns.get(name, header) != header:
                    raise InputError(f"--columns: {name} is mapped twice ({columns[name]!r} and {header!r})")
                columns[name] = header
    return {"strain_unit": args.strain_unit, "columns": columns,
            "strain_jitter": args.strain_jitter, "q_zero": args.q_zero}


def read_triaxial_csv(
    path: str | Path,
    strain_unit: str = "fraction",
    columns: Mapping[str, str] | None = None,
    strain_jitter: float = STRAIN_JITTER,
    q_zero: str = "keep",
    warn: Callable[[str], None] | None = None,
) -> list[TriaxialTest]:
    """Read and validate a triaxial CSV file; returns the tests in file order.

    strain_unit: "fraction" or "percent" (strains divided by 100 on reading).
    columns: project column name -> the file's header (see the module docstring); None: the
        file has the project's header.
    strain_jitter: largest axial-strain back-step (fraction, after the unit conversion) dropped
        as jitter; 0 refuses every reading that does not increase (repeats included).
    q_zero: "keep" (q as measured) or "first" (each test's first q reading subtracted).
    warn: called with one line per test that lost jitter rows (default: printed on stderr).
    """
    p = str(path)
    if strain_unit not in ("fraction", "percent"):
        raise InputError(f"--strain-unit must be 'fraction' or 'percent', not {strain_unit!r}")
    if not (isinstance(strain_jitter, (int, float)) and 0 <= strain_jitter <= STRAIN_JITTER_MAX):
        raise InputError(f"--strain-jitter must be a strain fraction in [0, {STRAIN_JITTER_MAX:g}] "
                         f"(larger back-steps are unloading), not {strain_jitter!r}")
    if q_zero not in Q_ZERO:
        raise InputError(f"--q-zero must be 'keep' or 'first', not {q_zero!r}")
    mapped = columns is not None
    names = _check_columns(columns) if mapped else {c: c for c in COLUMNS}
    warn = _stderr_warning if warn is None else warn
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
        try:
            fields = _split(s)
        except csv.Error as exc:
            raise _fail(p, lineno, f"not a CSV line ({exc})") from None
        if header is None:
            header, header_line = fields, lineno
            idx = _header_index(p, lineno, fields, names, mapped)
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
                raise _fail(p, lineno, f"column {_label(c, names)}: {tok!r} is not a number") from None
            if not math.isfinite(v):
                raise _fail(p, lineno, f"column {_label(c, names)}: {tok!r} is not a finite number")
            vals.append(v)
        s3, ea, q, ev = vals
        if s3 <= 0:
            raise _fail(p, lineno, f"{_label('sigma3_kpa', names)} must be > 0 (compression positive), "
                        f"found {fields[idx['sigma3_kpa']]}")
        rows.append((lineno, tid, s3, ea * scale, q, ev * scale))

    if header is None:
        raise _fail(p, None, f"no header line; expected {','.join(names[c] for c in COLUMNS)}")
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
            tests.append(_make_test(p, rows[start:i], strain_unit, strain_jitter, q_zero))
            start = i
    for t in tests:
        k = t.dropped_lines.size
        if k:
            listed = ", ".join(str(int(x)) for x in t.dropped_lines[:_LISTED_LINES])
            more = ", ..." if k > _LISTED_LINES else ""
            warn(f"{p}: test {t.test_id!r}: dropped {k} reading(s) whose eps_axial steps back by at most "
                 f"{strain_jitter:g} (measurement jitter; line(s) {listed}{more})")

    levels: list[float] = []
    for t in tests:
        if not any(abs(t.sigma3_kpa - l) <= SIGMA3_TOL * l for l in levels):
            levels.append(t.sigma3_kpa)
    if len(levels) < MIN_PRESSURES:
        got = ", ".join(f"{l:g}" for l in sorted(levels))
        raise _fail(p, None, f"only {len(levels)} confining pressure(s) ({got} kPa); "
                    f"the fit needs tests at {MIN_PRESSURES} or more")
    return tests


def _label(c: str, names: dict[str, str]) -> str:
    """A column as the user knows it: the file's header, with the project name if they differ."""
    return c if names[c] == c else f"{names[c]!r} ({c})"


def _header_index(p: str, lineno: int, fields: list[str], names: dict[str, str], mapped: bool) -> dict[str, int]:
    want = [names[c] for c in COLUMNS]
    if mapped:
        # the headers the user named first: a typo there is the likelier mistake
        missing = sorted((c for c in COLUMNS if names[c] not in fields), key=lambda c: names[c] == c)
        if missing:
            c = missing[0]
            shown = ", ".join(repr(f) for f in fields[:12]) + (", ..." if len(fields) > 12 else "")
            how = "named in --columns" if names[c] != c else "(not mapped by --columns)"
            raise _fail(p, lineno, f"no column {names[c]!r} for {c} {how}; the header has {shown}")
        dup = [h for h in want if fields.count(h) > 1]
        if dup:
            raise _fail(p, lineno, f"column {dup[0]!r} appears more than once in the header")
    else:
        unknown = [f for f in fields if f not in COLUMNS]
        missing = [c for c in COLUMNS if c not in fields]
        if unknown:
            raise _fail(p, lineno, f"unknown column(s) {', '.join(repr(u) for u in unknown)}; "
                        f"the header must be {','.join(COLUMNS)} (or map other headers with --columns)")
        if missing:
            raise _fail(p, lineno, f"missing column(s) {', '.join(missing)}; "
                        f"the header must be {','.join(COLUMNS)} (or map other headers with --columns)")
        if len(set(fields)) != len(fields):
            raise _fail(p, lineno, "duplicate column names in the header")
    return {c: fields.index(names[c]) for c in COLUMNS}


def _monotone(ea: np.ndarray, tol: float) -> tuple[np.ndarray, int | None]:
    """Rows kept by the jitter rule (see the module docstring): a row is kept when its strain
    exceeds every strain kept before it, dropped when it lies at most ``tol`` below the largest
    (``tol = 0``: none dropped); returns (keep mask, index of the first row refused, or None)."""
    keep = np.ones(ea.size, dtype=bool)
    top = ea[0]
    for k in range(1, ea.size):
        if ea[k] > top:
            top = ea[k]
        elif tol > 0 and top - ea[k] <= tol:
            keep[k] = False
        else:
            return keep, k
    return keep, None


def _make_test(p: str, rows: list, strain_unit: str, strain_jitter: float = STRAIN_JITTER,
               q_zero: str = "keep") -> TriaxialTest:
    lines = np.array([r[0] for r in rows], dtype=int)
    tid = rows[0][1]
    s3 = np.array([r[2] for r in rows])
    ea = np.array([r[3] for r in rows])
    q = np.array([r[4] for r in rows])
    ev = np.array([r[5] for r in rows])
    ref = float(np.median(s3))
    bad = np.nonzero(np.abs(s3 - ref) > SIGMA3_TOL * ref)[0]
    if bad.size:
        k = int(bad[0])
        raise _fail(p, int(lines[k]), f"sigma3_kpa of test {tid!r} varies by more than "
                    f"{100 * SIGMA3_TOL:g} % ({s3[k]:g} vs median {ref:g} kPa)")
    keep, back = _monotone(ea, strain_jitter)
    if back is not None:
        top = float(np.max(ea[:back]))
        why = (f"a back-step of {top - ea[back]:.3g} is unloading, not jitter (back-steps up to "
               f"{strain_jitter:g} are dropped; unloading is not supported)" if strain_jitter > 0 else
               "the jitter tolerance is 0: every reading must increase")
        raise _fail(p, int(lines[back]), f"eps_axial of test {tid!r} does not increase ({ea[back]:g} after {top:g}): {why}")
    dropped = lines[~keep]
    if not keep.all():
        lines, s3, ea, q, ev = lines[keep], s3[keep], ea[keep], q[keep], ev[keep]
    if lines.size < MIN_POINTS:
        extra = f" after dropping {dropped.size} jitter reading(s)" if dropped.size else ""
        raise _fail(p, int(lines[0]), f"test {tid!r} has {lines.size} points{extra}; at least {MIN_POINTS} are needed")
    if strain_unit == "fraction" and max(np.max(np.abs(ea)), np.max(np.abs(ev))) > 1.0:
        k = int(np.argmax(np.maximum(np.abs(ea), np.abs(ev))))
        raise _fail(p, int(lines[k]), f"strain {max(abs(ea[k]), abs(ev[k])):g} > 1 in test {tid!r}: "
                    "strains must be fractions (use --strain-unit percent for percent)")
    if q_zero == "first":
        q = q - q[0]
    return TriaxialTest(tid, float(np.mean(s3)), ea, q, ev, lines, dropped)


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
