"""Property-based bad-input tests (hypothesis): the triaxial CSV reader, the Duncan-Chang
tangent functions and the ``dlsm`` command line either give a clean answer or a one-line
InputError / exit code 2, never another exception."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from dlsm import cli
from dlsm.errors import InputError
from dlsm.material.duncan_chang import TABLE1, DCSettings, dc_tangent, pack, tangent_moduli
from dlsm.material.triaxial_data import COLUMNS, read_triaxial_csv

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
