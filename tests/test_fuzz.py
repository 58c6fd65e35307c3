"""Random bad input: every entry point answers with ParameterError (CLI: a message and exit 2), never a crash.

Property tests (hypothesis) of `--set` parsing, the parameter registry, the throttle profile and
`fuelsim run`. No simulation runs: the generated input is invalid by construction, and a guard makes
any attempt to load a solver fail the test. Known gaps that the properties would hit are excluded from
the strategies and pinned by strict xfail tests at the end, so fixing them turns those tests red.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fuelsim.api import MAX_RUNS
from fuelsim.cli import app, parse_assignments
from fuelsim.errors import FaultError, ParameterError
from fuelsim.faults.catalogue import get_fault
from fuelsim.model.inputs import REFERENCE_THROTTLE, NoiseMode, ThrottleProfile, time_grid_s
from fuelsim.model.parameters import BY_NAME, DEFAULTS, PARAMETERS, ParameterSet, lookup
from fuelsim.pipeline.sweep import EXECUTORS
from fuelsim.solver.backends import BACKENDS as SOLVERS

FUZZ = settings(max_examples=50, deadline=None)
FUZZ_WITH_FIXTURE = settings(
    max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def is_int_in(text: str, lower: int, upper: int) -> bool:
    """Whether click's int conversion (Python's int()) accepts `text` as a value in [lower, upper]."""
    try:
        return lower <= int(text) <= upper
    except ValueError:
        return False


# --- `--set NAME=VALUE` -------------------------------------------------------------------------

NAMES = st.text(max_size=30).filter(lambda n: "=" not in n and n.strip())
NUMBERS = st.floats(allow_nan=True, allow_infinity=True).map(repr)
NOT_NUMBERS = st.text(max_size=20).filter(lambda v: v.strip() and not is_float(v.strip()))
VALID_ITEMS = st.builds(lambda n, v: f"{n}={v}", NAMES, NUMBERS)
BAD_ITEMS = st.one_of(
    st.text(max_size=30).filter(lambda s: "=" not in s),  # no separator
    st.builds(lambda n, v: f"{n}={v}", st.sampled_from(["", " ", "\t"]), st.text(max_size=10)),  # no name
    st.builds(lambda n, v: f"{n}={v}", NAMES, st.sampled_from(["", " ", "\n\t"])),  # no value
    st.builds(lambda n, v: f"{n}={v}", NAMES, NOT_NUMBERS),  # not a number
)


@FUZZ
@given(st.lists(VALID_ITEMS, max_size=3), BAD_ITEMS, st.lists(VALID_ITEMS, max_size=3))
def test_parse_assignments_rejects_any_malformed_item(before, bad, after):
    with pytest.raises(ParameterError) as info:
        parse_assignments([*before, bad, *after])
    assert str(info.value).startswith("--set ") and len(str(info.value)) > len("--set ")


@FUZZ
@given(st.lists(st.one_of(st.text(max_size=40), VALID_ITEMS), max_size=5))
def test_parse_assignments_returns_floats_or_raises_parameter_error(items):
    try:
        values = parse_assignments(items)
    except ParameterError as exc:
        assert str(exc)
    else:
        assert all(isinstance(v, float) and k == k.strip() and k for k, v in values.items())


# --- the parameter registry ---------------------------------------------------------------------

UNKNOWN_NAMES = st.text(max_size=40).filter(lambda n: n not in BY_NAME)
# Values of every kind a caller might pass. Integers stay within the float range (see the xfail below).
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e308, max_value=1e308),
    st.integers(min_value=-(10**300), max_value=10**300),
    st.text(max_size=20),
    st.sampled_from(["nan", "inf", "-inf", "1e999", "0x10", "1_0", " 0.9 "]),
    st.none(),
    st.complex_numbers(),
    st.lists(st.floats(), max_size=2),
    st.booleans(),
)


@FUZZ
@given(UNKNOWN_NAMES, VALUES)
def test_unknown_parameter_names_raise_parameter_error(name, value):
    with pytest.raises(ParameterError, match="unknown parameter"):
        lookup(name)
    with pytest.raises(ParameterError, match="unknown parameter"):
        ParameterSet({name: value})


@FUZZ
@given(st.sampled_from(PARAMETERS), VALUES)
def test_check_returns_a_value_in_range_or_raises_parameter_error(parameter, value):
    try:
        checked = parameter.check(value)
    except ParameterError as exc:
        assert parameter.name in str(exc)
    else:
        assert isinstance(checked, float) and math.isfinite(checked)
        assert parameter.lower <= checked <= parameter.upper


@FUZZ
@given(st.dictionaries(st.one_of(st.sampled_from(list(BY_NAME)), UNKNOWN_NAMES), VALUES, max_size=4))
def test_parameter_sets_are_valid_or_refused_and_never_change_the_defaults(overrides):
    defaults = dict(DEFAULTS)
    try:
        values = ParameterSet(overrides)
    except ParameterError as exc:
        assert str(exc)
    else:
        for name, p in BY_NAME.items():
            assert p.lower <= values[name] <= p.upper
            assert values[name] == (p.check(overrides[name]) if name in overrides else p.default)
    assert dict(DEFAULTS) == defaults


# --- the throttle profile -----------------------------------------------------------------------

ANY_FLOATS = st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8)
TIMES = st.one_of(ANY_FLOATS, st.lists(st.floats(-1e3, 1e3), max_size=8, unique=True).map(sorted))
LEVELS = st.one_of(ANY_FLOATS, st.lists(st.floats(-0.1, 1.1), max_size=8))
# Breakpoints of equal count, so that many profiles get past the shape check and some are valid.
PAIRED = st.integers(0, 6).flatmap(
    lambda n: st.tuples(
        st.one_of(
            st.lists(st.floats(-1e3, 1e3), min_size=n, max_size=n, unique=True).map(sorted),
            st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=n, max_size=n),
        ),
        st.lists(st.one_of(st.floats(0, 1), st.floats(allow_nan=True, allow_infinity=True)), min_size=n, max_size=n),
    )
)


@FUZZ
@given(st.one_of(st.tuples(TIMES, LEVELS), PAIRED))
def test_throttle_profiles_are_valid_or_raise_parameter_error(profile):
    times, values = profile
    try:
        with np.errstate(over="ignore"):  # the step between +-1e308 breakpoints overflows to +inf: still > 0
            throttle = ThrottleProfile(tuple(times), tuple(values))
    except ParameterError as exc:
        assert str(exc)
        return
    t, v = np.asarray(times), np.asarray(values)
    with np.errstate(over="ignore"):
        assert t.size == v.size >= 1 and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)
    theta = throttle.sample(time_grid_s())
    assert np.all((theta >= 0) & (theta <= 1))


def test_the_reference_throttle_is_a_valid_profile():
    assert REFERENCE_THROTTLE.sample(np.array([0.0, 16.0, 40.0])).tolist() == [0.2, 0.9, 0.3]


# --- `fuelsim run` with invalid options ---------------------------------------------------------


def is_unknown_fault(name: str) -> bool:
    try:
        get_fault(name)
    except FaultError:
        return True
    except ValueError:  # '²' and other non-decimal digits: see the xfail test below
        return False
    return False


def not_one_of(choices):
    return st.text(max_size=20).filter(lambda s: s not in choices)


def bad_int(lower: int, upper: int):
    """Option text click accepts or refuses, but never an integer in [lower, upper]."""
    out_of_range = st.one_of(st.integers(max_value=lower - 1), st.integers(min_value=upper + 1)).map(str)
    text = st.text(max_size=12).filter(lambda s: not is_int_in(s, lower, upper))
    return st.one_of(out_of_range, text)


def out_of_range_assignment(parameter):
    values = st.floats(allow_nan=True, allow_infinity=True).filter(
        lambda v: not parameter.lower <= v <= parameter.upper
    )
    return values.map(lambda v: f"{parameter.name}={v!r}")


def invalid_assignment(item: str) -> bool:
    try:
        ParameterSet(parse_assignments([item]))
    except ParameterError:
        return True
    return False


BAD_SET = st.one_of(
    BAD_ITEMS,
    st.builds(lambda n, v: f"{n}={v}", NAMES.filter(lambda n: n.strip() not in BY_NAME), NUMBERS),
    st.sampled_from(PARAMETERS).flatmap(out_of_range_assignment),
).filter(invalid_assignment)

BAD_OPTIONS = st.one_of(
    st.text(max_size=30).filter(is_unknown_fault).map(lambda v: f"--fault={v}"),
    bad_int(1, MAX_RUNS).map(lambda v: f"--runs={v}"),
    bad_int(0, 2**63 - 1).map(lambda v: f"--seed={v}"),
    bad_int(0, 2).map(lambda v: f"--healthy-runs={v}"),  # the runs are 2
    BAD_SET.map(lambda v: f"--set={v}"),
    not_one_of([m.value for m in NoiseMode]).map(lambda v: f"--noise={v}"),
    bad_int(1, 1024).map(lambda v: f"--jobs={v}"),
    bad_int(1, 100_000).map(lambda v: f"--batch-size={v}"),
    not_one_of(EXECUTORS).map(lambda v: f"--executor={v}"),
    not_one_of(SOLVERS).map(lambda v: f"--solver={v}"),
    st.text(max_size=20).map(lambda v: f"--scheduler={v}"),  # needs --executor dask
    st.floats().map(lambda v: f"--rtol={v!r}"),  # needs --solver idas
)


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail loudly if an invalid request ever gets as far as loading a solver."""

    def refuse(*args, **kwargs):
        raise RuntimeError("a simulation started for an invalid request")

    monkeypatch.setattr("fuelsim.pipeline.sweep.get_solver", refuse)


@FUZZ_WITH_FIXTURE
@given(st.lists(BAD_OPTIONS, min_size=1, max_size=3))
def test_fuelsim_run_rejects_invalid_options_with_exit_2_and_writes_nothing(no_simulation, options):
    with tempfile.TemporaryDirectory() as folder:
        args = ["run", f"--out={Path(folder) / 'x.h5'}", "--runs=2", *options]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2, (args, result.output, result.exception)
        assert isinstance(result.exception, SystemExit)
        output = result.output
        assert output.strip() and "Traceback" not in output
        assert "error: " in output or "Invalid value" in output or "No such option" in output, output
        assert list(Path(folder).iterdir()) == []


# --- known gaps (strict: a fix makes these fail, then drop the marker and widen the strategies) -------


def test_a_non_decimal_digit_fault_name_is_a_fault_error():
    with pytest.raises(FaultError):
        get_fault("²")


def test_fuelsim_run_with_a_superscript_fault_exits_2(no_simulation, tmp_path):
    result = CliRunner().invoke(app, ["run", f"--out={tmp_path / 'x.h5'}", "--fault=²"])
    assert result.exit_code == 2


def test_an_integer_beyond_the_float_range_is_a_parameter_error():
    with pytest.raises(ParameterError):
        BY_NAME["pump_eta_vol"].check(10**400)


@pytest.mark.parametrize(
    ("times", "values"), [(("a",), (0.5,)), ((0.0, 1.0), ("x", 0.5)), (((0.0, 1.0), (2.0,)), (0.5, 0.5))]
)
def test_non_numeric_throttle_breakpoints_are_a_parameter_error(times, values):
    with pytest.raises(ParameterError):
        ThrottleProfile(times, values)
