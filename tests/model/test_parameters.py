"""The parameter registry and immutable parameter sets."""

from __future__ import annotations

import pytest

from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import FAULTS
from fuelsim.model.circuit import build_circuit
from fuelsim.model.parameters import DEFAULTS, MODEL_PARAMETERS, PARAMETERS, ParameterSet, lookup
from fuelsim.model.randomisation import REFERENCE_DRAWS


def test_registry_is_complete_and_consistent():
    names = [p.name for p in PARAMETERS]
    assert len(names) == len(set(names))
    for p in PARAMETERS:
        assert p.unit and p.description and p.section
        assert p.lower <= p.default <= p.upper, p.name
    assert build_circuit().parameter_names == tuple(p.name for p in MODEL_PARAMETERS)
    # Everything a fault, a draw or the issue's --set list names is registered.
    used = {d.parameter for d in REFERENCE_DRAWS} | {k for f in FAULTS for k in f.parameters}
    used |= {"pump_displacement", "boost_pressure", "prv_leak_area", "fmu_area_max", "bypass_area_max"}
    assert used <= set(names)


def test_issue_units():
    assert lookup("pump_displacement").unit == "m^3/rev"
    assert lookup("chamber_pressure").unit == "Pa"
    assert lookup("injector_area").unit == "m^2"
    assert lookup("bypass_area_max").default == pytest.approx(157e-6)  # healthy, not the saved 60 mm^2


def test_parameter_sets_are_immutable_and_copy_on_change():
    changed = DEFAULTS.with_values(pump_eta_vol=0.8)
    assert changed["pump_eta_vol"] == 0.8
    assert DEFAULTS["pump_eta_vol"] == 0.9093
    with pytest.raises(TypeError):
        DEFAULTS["pump_eta_vol"] = 0.5  # type: ignore[index]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"pump_eta_vol": 1.5}, r"pump_eta_vol=1.5 is out of range \[0.5, 1\]$"),
        ({"boost_pressure": -1}, r"boost_pressure=-1 Pa is out of range"),
        ({"injector_area": float("nan")}, r"injector_area=nan"),
        ({"no_such": 1.0}, r"unknown parameter 'no_such'"),
        ({"pump_eta_vol": "abc"}, r"'abc' is not a number"),
    ],
)
def test_bad_values_name_the_value_and_range(overrides, message):
    with pytest.raises(ParameterError, match=message):
        ParameterSet(overrides)


def test_the_docs_parameter_table_is_the_registry():
    from pathlib import Path

    from fuelsim.model.parameters import markdown_table

    docs = (Path(__file__).parents[2] / "docs" / "model.md").read_text(encoding="utf-8")
    start = docs.index("<!-- parameter table:")
    table = docs[docs.index("\n", start) + 1 : docs.index("<!-- end of parameter table -->")]
    assert table == markdown_table(), "regenerate with: python -m fuelsim.model.parameters"
