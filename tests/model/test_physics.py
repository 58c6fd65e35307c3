"""The optional physics parts (docs/model.md#optional-physics): Jet A properties against their table, the
cavitation law at points computed by hand, every part off is the reference."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from fuelsim.errors import ParameterError
from fuelsim.faults.catalogue import HEALTHY
from fuelsim.faults.kinds import FaultSpec, get_kind
from fuelsim.model import fluid
from fuelsim.model.circuit import REFERENCE, REFERENCE_PHYSICS, Physics, build_circuit
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.missions import TemperatureProfile
from fuelsim.model.parameters import DEFAULTS
from fuelsim.pipeline.runs import Mission, plan_run, simulate_run
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for

# JP-8 (Jet A-1 with the military additives), as tabulated in the ThermoS Modelica library
# (github.com/ravi6/ThermoS, Media/JP8.mo) from Bruno et al., "Thermodynamic, transport and chemical
# properties of reference JP-8", NIST (2010) and CRC Report No. 530, Handbook of Aviation Fuel
# Properties; the rows within -40 ... +60 degC. degC -> kg/m^3, Pa s, Pa.
DENSITY = {-40.0: 850.0, 0.0: 822.0, 20.0: 808.0}
DYNAMIC_VISCOSITY = {20.0: 1.368e-03, 30.0: 1.156e-03, 40.0: 9.933e-04, 50.0: 8.657e-04, 60.0: 7.632e-04}
VAPOUR_PRESSURE = {-40.0: 5.81, -20.0: 27.15, 0.0: 101.3, 20.0: 315.7, 40.0: 851.0, 60.0: 2037.0}
# No Jet A table of the bulk modulus was reachable: RP-1's (a kerosene of the same density), the
# isothermal tangent modulus at 1 atm of RocketProps' fit (rocketprops/props/RP1_prop.py) to REFPROP's
# RP-1 model (Huber et al., Energy & Fuels 23, 2009), at its nodes Tr = 0.35 ... 0.5. degC -> Pa.
BULK_MODULUS = {-36.38: 1.5813e9, -2.56: 1.3242e9, 31.27: 1.1004e9, 65.09: 0.9031e9}
K = 273.15
PRM = dict(DEFAULTS)


def _value(x) -> float:
    return float(ca.DM(x))


@pytest.mark.parametrize(("celsius", "value"), DENSITY.items())
def test_the_density_is_the_tables_within_one_percent(celsius, value):
    assert abs(_value(fluid.fuel_liquid_density(celsius + K, PRM)) / value - 1) < 0.01


@pytest.mark.parametrize(("celsius", "value"), DYNAMIC_VISCOSITY.items())
def test_the_viscosity_is_the_tables_within_one_percent(celsius, value):
    mu = _value(fluid.fuel_liquid_density(celsius + K, PRM)) * _value(fluid.fuel_kinematic_viscosity(celsius + K, PRM))
    assert abs(mu / value - 1) < 0.01


@pytest.mark.parametrize(("celsius", "value"), VAPOUR_PRESSURE.items())
def test_the_vapour_pressure_is_the_tables_within_one_percent(celsius, value):
    assert abs(_value(fluid.fuel_vapour_pressure(celsius + K, PRM)) / value - 1) < 0.01


@pytest.mark.parametrize(("celsius", "value"), BULK_MODULUS.items())
def test_the_bulk_modulus_is_the_tables_within_one_percent(celsius, value):
    assert abs(_value(fluid.fuel_bulk_modulus(celsius + K, PRM)) / value - 1) < 0.01


def test_the_temperature_part_compresses_the_fuel_by_its_bulk_modulus():
    # the mixture density's liquid term exp(-(p - p0)/beta_L) with beta_L at the fuel's temperature:
    # 10 bar over the atmosphere, no air, fuel at +55 degC: beta_L = 1.3 GPa exp(-5.516e-3 * 55) by hand
    from fuelsim.model.circuit import _fluid

    symbols = {name: ca.SX.sym(name) for name in DEFAULTS}
    derived = _fluid(type("Builder", (), {"prm": symbols})(), {}, Physics(temperature=True))
    pressure = DEFAULTS["atmospheric_pressure"] + 1e6
    density = ca.Function("rho", list(symbols.values()), [fluid.mixture_density(pressure, derived)])
    values = {**DEFAULTS, "fuel_temperature": 328.15, "air_fraction": 0.0}
    rho_liquid = 822.1 - 0.6918 * 55.0
    by_hand = rho_liquid * math.exp(1e6 / (1.3e9 * math.exp(-5.516e-3 * 55.0)))
    assert abs(float(density(*values.values())) / by_hand - 1) < 1e-12


def test_the_cold_viscosity_the_table_does_not_give_is_within_the_fuel_specifications():
    # below 20 degC the Walther law extrapolates the table: ASTM D1655 allows at most 8 mm^2/s at
    # -20 degC, ASTM D7566 12 mm^2/s at -40 degC; and the viscosity rises monotonically on cooling
    nu = [_value(fluid.fuel_kinematic_viscosity(c + K, PRM)) * 1e6 for c in (-40, -20, 0, 20)]
    assert 2.0 < nu[1] < 8.0 and nu[0] < 12.0 and nu == sorted(nu, reverse=True)


def test_every_part_off_is_the_reference_model():
    assert build_circuit(physics=Physics()) is REFERENCE is build_circuit()
    both = build_circuit(physics=Physics(temperature=True, cavitation=True))
    assert both.parameter_names[: REFERENCE.p.numel()] == REFERENCE.parameter_names
    assert both.signal_names == (*REFERENCE.signal_names, "T_Fuel")
    with pytest.raises(ParameterError, match="unknown physics part 'drives'; parts: temperature, cavitation"):
        Physics.of(["drives"])


def test_every_combination_of_parts_stays_one_model_however_many_are_built():
    # `fuelsim cache info` builds all 8; the cache held 8 models of any kind, so the reference was
    # evicted and build_circuit() no longer returned REFERENCE (models compare by identity).
    from itertools import combinations

    from fuelsim.model.parameters import PHYSICS_PARTS

    every = [Physics.of(c) for n in range(4) for c in combinations(PHYSICS_PARTS, n)]
    first = [build_circuit(physics=physics) for physics in every]
    for i in range(9):
        build_circuit(lambda b, i=i: b.quantity("extra", "i", i + 0 * b.prm["gravity"]))
    assert [build_circuit(physics=physics) for physics in every] == first and build_circuit() is REFERENCE


@pytest.fixture(scope="module")
def cavitation_solver():
    return get_solver(options_for("trapezoid"), build_circuit(physics=Physics(cavitation=True)))


@pytest.fixture(scope="module")
def reference_solver():
    return get_solver(options_for("trapezoid"))


def _run(solver, physics=REFERENCE_PHYSICS, extra=(), fixed=None, noise=NoiseMode.independent, mission=None):
    plan = plan_run(3, 7, HEALTHY, 0, fixed or {}, noise, extra=extra, physics=physics, mission=mission)
    return simulate_run(plan, solver)


def test_cavitation_changes_nothing_at_the_reference_boost(cavitation_solver, reference_solver):
    on = _run(cavitation_solver, Physics(cavitation=True))
    off = _run(reference_solver)
    assert np.max(np.abs(on - off) / np.maximum(np.abs(off), 1e-300)) <= 1e-9


def _hand_filling(boost_pa, speed_rad_s, filter_pa=0.0):
    """The NPSH law of section 13.2, by hand: margin over the vapour pressure and the required
    suction pressure, then the C1 S-curve over 50 kPa."""
    ratio_sq = (speed_rad_s / 628.32) ** 2
    margin = boost_pa - filter_pa * ratio_sq - 315.7 - 3e4 * ratio_sq
    x = margin / 5e4
    return 0.0 if x <= 0 else 2 * x * x if x < 0.5 else 1 - 2 * (1 - x) ** 2 if x < 1 else 1.0


@pytest.mark.parametrize(
    ("boost_pa", "speed_rad_s", "filter_pa", "filling"),
    [
        # 0.7 bar at full speed: margin 39684.3 Pa, X = 0.793686, 1 - 2 (0.206314)^2
        (0.7e5, 628.32, 0.0, 1 - 2 * (1 - (0.7e5 - 315.7 - 3e4) / 5e4) ** 2),
        # 0.5 bar at full speed: margin 19684.3 Pa, X = 0.393686, 2 X^2
        (0.5e5, 628.32, 0.0, 2 * ((0.5e5 - 315.7 - 3e4) / 5e4) ** 2),
        # 2 bar, a strainer of 1.5 bar at 80 % speed: margin 2e5 - 0.64 (1.5e5 + 3e4) - 315.7 = 84484.3: full
        (2e5, 0.8 * 628.32, 1.5e5, 1.0),
    ],
)
def test_the_pump_fills_as_the_npsh_law_says_at_three_points_by_hand(boost_pa, speed_rad_s, filter_pa, filling):
    model = build_circuit(physics=Physics(cavitation=True))
    assert abs(_hand_filling(boost_pa, speed_rad_s, filter_pa) - filling) < 1e-15
    values = DEFAULTS.with_values(boost_pressure=boost_pa, inlet_filter_drop_nominal=filter_pa)
    p = values.vector(model.parameter_names)
    z = [60.0, 30.0, 1.0, 15.0, 900.0]  # a running network: 60 bar pump gain, 0.9 kg/s chain
    x, u = [5.0], [speed_rad_s, 0.3]
    got = float(model.quantities["pump_inlet"](x, z, u, p)[1])
    assert abs(got - filling) <= 1e-12
    # and the pump delivers that fraction of its displacement, its leakage at the gain from the inlet
    rho = dict(zip(model.quantity_names["densities"], np.array(model.densities(x, z, u, p)).ravel(), strict=True))
    d = values["pump_displacement"] / (2 * math.pi)
    k_leak = (1 - values["pump_eta_vol"]) * d * 628.32 / 1.55e6
    gain = 60e5 + filter_pa * (speed_rad_s / 628.32) ** 2
    expected = (rho["T"] + rho["P"]) / 2 * (filling * d * speed_rad_s - k_leak * gain)
    pump = float(model.mass_flows(x, z, u, p)[0])
    assert abs(pump - expected) <= 1e-12 * abs(expected)


def test_a_low_boost_starves_the_pump_at_high_speed_first(cavitation_solver, reference_solver):
    low = (FaultSpec(get_kind("reservoir", "low_boost_pressure"), 1.3e5),)  # 0.7 bar absolute
    on = _run(cavitation_solver, Physics(cavitation=True), low, noise=NoiseMode.off)
    off = _run(reference_solver, extra=low, noise=NoiseMode.off)
    j, speed = REFERENCE.index("output", "Flow_Pump"), off[:, REFERENCE.index("output", "RPM_Motor")]
    # full filling while 0.7e5 - 315.7 - 3e4 (w/628.32)^2 >= 5e4 Pa: up to 509.1 rad/s of the ramp
    below = speed < 509.0
    assert np.max(np.abs(on[below, j] - off[below, j])) <= 1e-9 * np.max(np.abs(off[below, j]))
    plateau = 2000  # 10 s at full speed
    assert on[plateau, j] < 0.9 * off[plateau, j]


def test_a_clogged_strainer_starves_the_pump_from_its_onset_and_is_nothing_at_zero(cavitation_solver):
    on = Physics(cavitation=True)
    healthy = _run(cavitation_solver, on)
    kind = get_kind("inlet_filter", "clogging")
    assert np.array_equal(_run(cavitation_solver, on, (FaultSpec(kind, 0.0),)), healthy)
    from fuelsim.faults.profiles import Profile

    clogged = _run(cavitation_solver, on, (FaultSpec(kind, 1.4e5, Profile("abrupt", 18.0)),))
    assert np.array_equal(clogged[:3600], healthy[:3600])
    j = REFERENCE.index("output", "Flow_Pump")  # margin 2e5 - 1.4e5 - 315.7 - 3e4 = 29684 Pa: filling 0.70
    assert clogged[4000, j] < 0.85 * healthy[4000, j]


def test_the_strainer_kind_needs_the_cavitation_part():
    clogged = FaultSpec(get_kind("inlet_filter", "clogging"), 5e4)
    with pytest.raises(ParameterError, match="inlet_filter.clogging needs the cavitation part of the physics on"):
        plan_run(0, 0, HEALTHY, 0, {}, NoiseMode.off, extra=(clogged,))


def node_balances(model, solver, plan) -> np.ndarray:
    """Per sample, the mass balances of node P (pump = bypass + PRV + FMU) and of the chain's end
    (check valve = injector) from the solved network, relative to the pump flow."""
    from fuelsim.pipeline.runs import run_inputs

    inputs = run_inputs(plan)
    schedule = plan.schedule()
    p = np.tile(plan.parameters.vector(model.parameter_names), (inputs.speed_rad_s.size, 1))
    p = p if schedule is None else schedule
    traj = solver.simulate(p[0], inputs, schedule)
    u = np.column_stack([inputs.speed_rad_s, inputs.throttle])
    n = len(u)
    flows = np.array(model.mass_flows.map(n)(traj.state.T, traj.algebraic.T, u.T, p.T)).T
    f = dict(zip((b.name for b in model.branches), flows.T, strict=True))
    scale = np.max(np.abs(f["pump"]))
    return np.column_stack([f["pump"] - f["bypass"] - f["prv"] - f["fmu"], f["check_valve"] - f["injector"]]) / scale


def test_a_fuel_temperature_mission_logs_t_fuel_and_balances_mass():
    physics = Physics(temperature=True)
    model = build_circuit(physics=physics)
    solver = get_solver(options_for("trapezoid"), model)
    profile = TemperatureProfile((0.0, 10.0, 25.0), (233.15, 233.15, 323.15))
    plan = plan_run(3, 7, HEALTHY, 0, {}, NoiseMode.independent, physics=physics, mission=Mission(temperature=profile))
    y = simulate_run(plan, solver)
    t = np.arange(6001) * 0.005
    assert np.array_equal(y[:, model.index("output", "T_Fuel")], np.interp(t, (0, 10, 25), (233.15, 233.15, 323.15)))
    assert np.max(np.abs(node_balances(model, solver, plan))) < 1e-6
    # cold fuel leaks less through the pump (laminar leakage goes as 1/mu): more pump flow at -40 degC
    warm = simulate_run(plan_run(3, 7, HEALTHY, 0, {"fuel_temperature": 323.15}, NoiseMode.independent,
                                 physics=physics), solver)  # fmt: skip
    j = model.index("output", "Flow_Pump")
    assert y[1900, j] > 1.2 * warm[1900, j]
    with pytest.raises(ParameterError, match="needs the temperature part of the physics on"):
        plan_run(0, 0, HEALTHY, 0, {}, NoiseMode.off, mission=Mission(temperature=profile))
    with pytest.raises(ParameterError, match="fuel temperature -60 degC is out of range"):
        TemperatureProfile((0.0,), (213.15,))
