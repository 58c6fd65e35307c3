"""Component laws against their defining properties (model.md sections 3 and 4)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from reference_values import DENSITY

from fuelsim.model import components as c
from fuelsim.model.fluid import mixture_density
from fuelsim.model.parameters import DEFAULTS


def smooth(x, f):
    return float(c.smooth_opening(ca.DM(x), f))


@pytest.mark.parametrize("f", [0.01, 0.05, 0.1, 0.5])
def test_smoothing_is_c1_clamped_and_symmetric(f):
    assert smooth(-0.3, f) == 0 and smooth(0.0, f) == 0
    assert smooth(1.0, f) == 1 and smooth(1.7, f) == 1
    x = ca.SX.sym("x")
    s = c.smooth_opening(x, f)
    value = ca.Function("s", [x], [s])
    slope = ca.Function("ds", [x], [ca.jacobian(s, x)])
    eps = 1e-9
    for knot in (0.0, f / 2, 1 - f / 2, 1.0):  # value and slope continuous at every knot
        assert float(value(knot - eps)) == pytest.approx(float(value(knot + eps)), abs=1e-7)
        assert float(slope(knot - eps)) == pytest.approx(float(slope(knot + eps)), abs=1e-6)
    for xi in np.linspace(0, 1, 41):
        assert smooth(xi, f) + smooth(1 - xi, f) == pytest.approx(1.0, abs=1e-12)


def test_smoothing_middle_is_the_shifted_line():
    # f = 0.1: slope 1/(1 - f/2) crossing zero at f/4 (model.md 4.2); the FMU area at theta 0.2 is 18.43 mm^2.
    assert smooth(0.5, 0.1) == pytest.approx(0.5)
    assert smooth(0.2, 0.1) == pytest.approx((0.2 - 0.025) / 0.95)
    area = float(c.opening_area(ca.DM(0.2), 1e-4, 1e-8, 0.1))
    assert area == pytest.approx(18.429e-6, rel=1e-4)


def test_smoothing_factor_zero_is_a_clamp():
    for xi, want in [(-1, 0), (0.3, 0.3), (0.999, 0.999), (2, 1)]:
        assert smooth(xi, 0.0) == pytest.approx(want, abs=1e-9)


ORIFICE = dict(area_m2=20e-6, discharge_coefficient=0.64, density_kg_m3=784.0, viscosity_m2_s=9.6e-7, re_crit=150.0)


def orifice(dp, **kw):
    args = {**ORIFICE, **kw}
    return float(c.orifice_mass_flow(ca.DM(dp), *args.values()))


@given(st.floats(min_value=-1e7, max_value=1e7, allow_nan=False))
def test_orifice_law_is_odd_and_monotone(dp):
    assert orifice(-dp) == pytest.approx(-orifice(dp), rel=1e-12, abs=1e-300)
    assert orifice(dp + abs(dp) * 1e-3 + 1.0) > orifice(dp)


def test_orifice_turbulent_and_laminar_limits():
    cd, a, rho = 0.64, 20e-6, 784.0
    dp = 5e6  # far above dp_crit ~ 0.8 Pa: the turbulent law
    assert orifice(dp) == pytest.approx(cd * a * math.sqrt(2 * rho * dp), rel=1e-9)
    dp_crit = math.pi * rho / (8 * a) * (9.6e-7 * 150 / cd) ** 2
    slope0 = cd * a * math.sqrt(2 * rho) / math.sqrt(dp_crit)
    assert orifice(1e-6 * dp_crit) / (1e-6 * dp_crit) == pytest.approx(slope0, rel=1e-6)
    # dp_crit examples of model.md 4.1
    for area, want in [(1e-10, 1.56e5), (1e-8, 1.56e3)]:
        assert math.pi * rho / (8 * area) * (9.6e-7 * 150 / cd) ** 2 == pytest.approx(want, rel=0.01)


def test_pump_delivery_and_laminar_leakage():
    d_rev = 40.7e-6
    ideal = float(c.pump_mass_flow(2e5, 2e5, 628.32, d_rev, 0.9093, 628.32, 1.55e6, 784.0))
    assert ideal == pytest.approx(784.0 * d_rev / (2 * math.pi) * 628.32, rel=1e-12)
    leak = ideal - float(c.pump_mass_flow(2e5, 2e5 + 6.735e6, 628.32, d_rev, 0.9093, 628.32, 1.55e6, 784.0))
    # K_leak = 2.3816e-10 m^3/(s Pa): 1.604e-3 m^3/s at 67.35 bar (model.md 4.3).
    assert leak / 784.0 == pytest.approx(1.604e-3, rel=1e-3)
    at_rest = float(c.pump_mass_flow(2e5, 2e5 + 1e5, 0.0, d_rev, 0.9093, 628.32, 1.55e6, 784.0))
    assert at_rest == pytest.approx(-784.0 * 2.3816e-10 * 1e5, rel=1e-3)


@pytest.mark.parametrize(("pressure_pa", "density"), sorted(DENSITY.items()))
def test_mixture_density_table(pressure_pa, density):
    assert float(mixture_density(ca.DM(pressure_pa), DEFAULTS)) == pytest.approx(density, abs=1e-3)


def test_tank_inlet_pressure_has_the_hydrostatic_head():
    rho = float(mixture_density(ca.DM(1.27502e6), DEFAULTS))
    p = float(c.tank_inlet_pressure(5.0, 1.27502e6, rho, 9.81, 1.0, 0.1))
    assert p == pytest.approx(13.12721e5, rel=1e-6)  # model.md 9.2
