"""The FMU the tests of tests/fmu share: built once per session (healthy, with its sources) and extracted."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from fmpy import extract, read_model_description

from fuelsim.fmu.build import build_fmu


@pytest.fixture(scope="session")
def fmu(tmp_path_factory):
    """The healthy FMU with its sources, built once, and extracted."""
    folder = tmp_path_factory.mktemp("fmu")
    built = build_fmu(folder / "circuit.fmu", with_sources=True)
    unzipped = extract(built.path, unzipdir=folder / "unzipped")
    md = read_model_description(built.path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return SimpleNamespace(built=built, path=built.path, unzipped=unzipped, md=md, vr=vr)
