"""Property-based bad-input tests (hypothesis): the triaxial CSV reader (with its options), the
Duncan-Chang tangent functions, the parameters file of ``dlsm predict`` and the ``dlsm`` command
line either give a clean answer or a one-line InputError / exit code 2, never another exception."""

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from dlsm import cli
from dlsm.errors import InputError
from dlsm.material.duncan_chang import TABLE1, DCSettings, dc_tangent, pack, tangent_moduli
from dlsm.material.triaxial_data import COLUMNS, parse_column_map, read_triaxial_csv

FAST = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

# -- triaxial CSV -----------------------------------------------------------------------------
NUMBERS = hs.one_of(
    hs.floats(allow_nan=True, allow_infinity=True).map(repr),
    hs.integers(-10**6, 10**6).map(str),
    hs.sampled_from(["", " ", "nan", "inf", "-inf", "1e400", "abc", "0x10", "1,5", "1;2", "\"3\"",
                     "1e-400", "0", "-0", "100", "300", "0.01", "0.1", "\ufeff1", "１２"]),
)
CELL = hs.one_of(NUMBERS, hs.text(max_size=8), hs.sampled_from(list(COLUMNS) + ["T1", "T2", "#"]))
ROW = hs.lists(CELL, min_size=0, max_size=7).map(",".join)


@hs.composite
def csv_text(draw):
    """A header (correct, shuffled, or random) and rows (well-formed numbers or junk)."""
    kind = draw(hs.integers(0, 3))
    if kind == 0:
        header = ",".join(COLUMNS)
    elif kind == 1:
        header = ",".join(draw(hs.permutations(list(COLUMNS))))
    elif kind == 2:
        header = ",".join(draw(hs.lists(hs.sampled_from(list(COLUMNS) + ["x", ""]), max_size=7)))
    else:
        header = draw(ROW)
    good_row = hs.tuples(hs.sampled_from(["A", "B", "C"]), hs.sampled_from([100, 200, 300, 0, -5]),
                         hs.floats(0, 0.2), hs.floats(-10, 2000), hs.floats(-0.1, 0.1)).map(
        lambda t: ",".join(str(x) for x in t))
    rows = draw(hs.lists(hs.one_of(good_row, ROW, hs.text(max_size=30)), max_size=25))
    sep = draw(hs.sampled_from(["\n", "\r\n", "\r"]))
    return sep.join([header] + rows)


@FAST
@given(text=csv_text(), unit=hs.sampled_from(["fraction", "percent", "permille"]))
def test_triaxial_csv_reader_returns_tests_or_raises_input_error(tmp_path, text, unit):
    path = tmp_path / "data.csv"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        tests = read_triaxial_csv(path, strain_unit=unit)
    except InputError as exc:
        assert "\n" not in str(exc)  # one line
        return
    assert tests  # a success returns tests, each with finite data
    for t in tests:
        assert t.sigma3_kpa > 0
        for a in (t.eps_axial, t.q_kpa, t.eps_vol):
            assert np.all(np.isfinite(a))


# lab headers the --columns fuzz maps the project's names to (one with a comma, one with a quote)
LAB_NAMES = dict(zip(COLUMNS, ["Test", "Cell (kPa)", "Axial strain, %", "q (kPa)", 'Vol "strain"']))


@hs.composite
def lab_csv_and_columns(draw):
    """A file in a lab layout (renamed, quoted or missing headers, an extra column) with the
    --columns text for it: right, partly wrong, or junk."""
    names = dict(LAB_NAMES)
    header_names = [names[c] for c in COLUMNS] + ["Time (s)"]
    header_names = draw(hs.permutations(header_names))
    if draw(hs.integers(0, 3)) == 0:
        header_names = header_names[: draw(hs.integers(0, len(header_names)))]
    header = ",".join('"' + h.replace('"', '""') + '"' if ("," in h or '"' in h) else h for h in header_names)
    if draw(hs.integers(0, 2)) == 0:
        body = draw(csv_text()).splitlines()[1:]  # junk rows
    else:  # three good tests, in the header's column order, with back-steps of every size
        body = []
        for tid, s3 in (("A", 100), ("B", 300), ("C", 900)):
            eps = np.linspace(0.0, 0.05, draw(hs.integers(6, 10)))
            for k, e in enumerate(eps):
                vals = {"Test": tid, "Cell (kPa)": s3, "Axial strain, %": e, "q (kPa)": e / (1e-5 + 5e-4 * e),
                        'Vol "strain"': 0.2 * e, "Time (s)": k}
                body.append(",".join(str(vals[h]) for h in header_names))
                if k and draw(hs.integers(0, 5)) == 0:  # mostly jitter, now and then unloading
                    vals["Axial strain, %"] = e - draw(hs.sampled_from([0.0, 1e-6, 4e-6, 9e-6] * 3 + [2e-5, 1e-3]))
                    body.append(",".join(str(vals[h]) for h in header_names))
    sep = draw(hs.sampled_from(["\n", "\r\n"]))
    text = sep.join([header] + body)
    mapping = ",".join(f'{c}="{names[c]}"' if ('"' not in names[c]) else f"{c}={names[c]}" for c in COLUMNS)
    columns = draw(hs.one_of(hs.just(mapping), hs.just(mapping), hs.text(max_size=40),
                             hs.lists(hs.tuples(hs.sampled_from(list(COLUMNS) + ["x"]), hs.text(max_size=8)),
                                      max_size=6).map(lambda kv: ",".join(f"{k}={v}" for k, v in kv))))
    return text, columns


@FAST
@given(case=lab_csv_and_columns(), unit=hs.sampled_from(["fraction", "percent"]),
       jitter=hs.one_of(hs.sampled_from([0.0, 1e-5, 1e-3, -1.0, 2e-3]), hs.floats(allow_nan=True)),
       q_zero=hs.sampled_from(["keep", "first", "median"]))
def test_triaxial_csv_reader_options_return_tests_or_raise_input_error(tmp_path, case, unit, jitter, q_zero):
    text, columns = case
    path = tmp_path / "lab.csv"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    said: list[str] = []
    try:
        tests = read_triaxial_csv(path, strain_unit=unit, columns=parse_column_map(columns),
                                  strain_jitter=jitter, q_zero=q_zero, warn=said.append)
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    assert tests and all("\n" not in w for w in said) and len(said) <= len(tests)
    for t in tests:
        assert t.sigma3_kpa > 0 and np.all(np.diff(t.eps_axial) > 0)  # jitter dropped, never kept
        for a in (t.eps_axial, t.q_kpa, t.eps_vol):
            assert np.all(np.isfinite(a))
        if q_zero == "first":
            assert t.q_kpa[0] == 0.0


@FAST
@given(data=hs.binary(max_size=300))
def test_triaxial_csv_reader_on_random_bytes(tmp_path, data):
    path = tmp_path / "bytes.csv"
    path.write_bytes(data)
    with pytest.raises(InputError):
        read_triaxial_csv(path)  # random bytes never make a 3-pressure data set


def test_triaxial_csv_reader_on_unreadable_paths(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_triaxial_csv(tmp_path / "missing.csv")
    with pytest.raises(InputError, match="cannot read"):
        read_triaxial_csv(tmp_path)  # a folder


# -- the parameters file of dlsm predict ------------------------------------------------------
JSON_SCALAR = hs.one_of(hs.none(), hs.booleans(), hs.integers(-10**400, 10**400),
                        hs.floats(allow_nan=True, allow_infinity=True), hs.text(max_size=10),
                        hs.sampled_from(["1e3", "nan", "-inf", "0x10", ""]))
JSON_VALUE = hs.recursive(JSON_SCALAR, lambda inner: hs.one_of(hs.lists(inner, max_size=3),
                                                               hs.dictionaries(hs.text(max_size=5), inner, max_size=3)),
                          max_leaves=8)
# values near and beyond each range limit (K, n, phi, Rf, pa) and plain wrong ones
EDGE = hs.one_of(JSON_VALUE, hs.sampled_from([-1.0, 0.0, 1e-300, 0.999999, 1.0, 1.0000001, 3.0, 89.999, 90.0,
                                              1e6, 1.0000001e6, 1e308, -1e308, 101325.0]))


@hs.composite
def params_json(draw):
    """A parameters file: arbitrary JSON, or the Table 1 parameters with some values replaced,
    some keys dropped or added."""
    kind = draw(hs.integers(0, 3))
    if kind == 0:
        return json.dumps(draw(JSON_VALUE))
    if kind == 1:
        return draw(hs.text(max_size=60))
    d = TABLE1[draw(hs.sampled_from(sorted(TABLE1)))].to_dict()
    for k in draw(hs.lists(hs.sampled_from(sorted(d)), max_size=4)):
        d[k] = draw(EDGE)
    for k in draw(hs.lists(hs.sampled_from(sorted(d)), max_size=2 if kind == 2 else 0)):
        d.pop(k, None)
    d.update(draw(hs.dictionaries(hs.text(max_size=5), JSON_VALUE, max_size=2)))
    return json.dumps(d)


@FAST
@given(text=params_json(), sigma3=hs.sampled_from(["300", "10", "1e-3", "1e5", "1e250"]),
       model=hs.sampled_from(["original", "modified"]))
def test_predict_params_file_gives_curves_or_one_line_error(tmp_path, capsys, text, sigma3, model):
    path = tmp_path / "params.json"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    capsys.readouterr()
    rc = cli.main(["predict", str(path), "--sigma3", sigma3, "--model", model, "--steps", "4", "--eps-max", "0.05"])
    out, err = capsys.readouterr()
    assert rc in (0, 2) and "Traceback" not in err, (text, err)
    if rc == 2:
        assert err.count("\n") == 1 and f"{path}" in err, err  # one line, naming the file
        return
    rows = out.splitlines()
    assert rows[0] == "eps_axial,q_kpa,eps_vol" and len(rows) == 6
    data = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    assert np.all(np.isfinite(data)) and np.all(data[:, 1] >= 0)  # drained compression: q >= 0


# -- Duncan-Chang tangent -------------------------------------------------------------------
FINITE = hs.floats(-1e7, 1e7, allow_nan=False, allow_infinity=False)
ANY = hs.floats(allow_nan=True, allow_infinity=True)
SETTINGS = [DCSettings(), DCSettings(modified=False), DCSettings(nu_cap=0.25, nu_star=0.25)]


@FAST
@given(s1=FINITE, s3=FINITE, mat=hs.sampled_from(sorted(TABLE1)), k=hs.integers(0, 2))
def test_tangent_of_finite_stress_is_finite_positive_and_capped(s1, s3, mat, k):
    st = SETTINGS[k]
    s1, s3 = max(s1, s3), min(s1, s3)  # the contract: sigma1 >= sigma3
    r = tangent_moduli(s1, s3, TABLE1[mat], st)
    e, nu = float(r.E_t_kpa), float(r.nu_t)
    assert math.isfinite(e) and e > 0
    assert math.isfinite(nu) and 0.0 <= st.nu_min <= nu <= st.nu_cap
    # the scalar kernel gives the same numbers (it is what the engine calls)
    e2, nu2, fl2 = dc_tangent(s1, s3, pack(TABLE1[mat], st))
    assert (e2, nu2, fl2) == (e, nu, int(r.flags))


@FAST
@given(s1=ANY, s3=ANY, mat=hs.sampled_from(sorted(TABLE1)))
def test_tangent_of_any_float_never_raises(s1, s3, mat):
    # NaN/inf stress (a diverged run) must not crash the kernel; finite pairs in either order
    # still give a finite positive modulus (q < 0 counts as 0)
    r = tangent_moduli(s1, s3, TABLE1[mat])
    if math.isfinite(s1) and math.isfinite(s3):
        assert math.isfinite(float(r.E_t_kpa)) and float(r.E_t_kpa) > 0
        assert 0.0 <= float(r.nu_t) <= DCSettings().nu_cap


@FAST
@given(s=hs.lists(hs.tuples(FINITE, FINITE), min_size=1, max_size=50))
def test_tangent_vectorised_matches_elementwise(s):
    a = np.array(s)
    s1, s3 = a.max(axis=1), a.min(axis=1)
    r = tangent_moduli(s1, s3, TABLE1["II"])
    for i in range(len(s)):
        one = tangent_moduli(s1[i], s3[i], TABLE1["II"])
        assert (r.E_t_kpa[i], r.nu_t[i], r.flags[i]) == (one.E_t_kpa, one.nu_t, one.flags)


# -- the command line -----------------------------------------------------------------------
# Random argument lists over the real commands and options, with values that are all wrong
# in some way (missing files, non-numbers, non-positive or absurd sizes) or harmless: a run
# that the CLI accepts must be cheap (bench --particles 8), so no value builds a big model.
TOKENS = hs.sampled_from([
    "fit", "predict", "lattice", "bench", "nosuch", "-h", "--help", "--json", "--plot", "-o",
    "--output", "--strain-unit", "fraction", "percent", "--no-refine", "--sigma3", "--eps-max",
    "--model", "original", "modified", "--steps", "--size", "--bonds", "--export", "--mesh-size",
    "--particles", "patch", "triaxial", "dam", "cube", "missing.csv", "missing.json", "out.png",
    "-1", "0", "nan", "inf", "-inf", "abc", "", "1e9", "1e300", "8", "--", "-", "--=", "-x",
    "--columns", "q_kpa=q", "eps_axial=\"Axial strain, %\"", "x=y", "=", "--strain-jitter", "1e-5", "1e-2",
    "--q-zero", "keep", "first",
])


def _number(a: str) -> bool:
    try:
        float(a)
    except ValueError:
        return False
    return True


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(argv=hs.lists(hs.one_of(TOKENS, hs.text(max_size=6)), max_size=8))
def test_cli_with_random_arguments_exits_0_or_2_without_traceback(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command == "bench":  # a benchmark that runs must be tiny: the last option wins
        argv = argv + ["--particles", "8", "--steps", "1"]
    if command == "lattice":  # no valid small particle size (a big lattice is not bad input)
        argv = [a if not (_number(a) and 0 < float(a) < 0.05) else "abc" for a in argv]
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse: --help (0) and usage errors (2)
        rc = exc.code
    err = capsys.readouterr().err
    assert rc in (0, 2), (argv, rc, err)
    assert "Traceback" not in err
    if rc == 2:
        assert err.strip(), argv  # says why
