"""The fuel circuit, declared by name from its components (docs/model.md#circuit-topology, #dae, #logged-outputs).

    x' = f(x, z, u, p),   0 = g(x, z, u, p)

x = tank liquid volume [m^3]; z = the pressure drops across the pump and the three series orifices
in bar and the mass flow of that series chain in g/s; u = (motor speed [rad/s], throttle [1]);
p = every model parameter of the registry, in registry order. g = mass balances at node P and the
check valve [g/s] and, for each series orifice, its drop against the inverse orifice law [bar]: the
same network as the node balances of docs/model.md#equations, written so that Newton converges when the
chain carries almost no flow.

Every name, unit, order and size lives in the declaration below (`declare_circuit`); the frozen
`Model` it builds is the only source of them. `build_circuit()` returns the reference circuit;
`build_circuit(extension, ...)` the same circuit with further declarations (docs/model.md section
6.6 shows one). Fault modes and per-run draws are values of p, never another model.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca

from fuelsim.errors import ParameterError
from fuelsim.model import components as c
from fuelsim.model import fluid
from fuelsim.model.declaration import Extension, Model, ModelBuilder, Sensor
from fuelsim.model.fluid import mixture_density
from fuelsim.model.parameters import MODEL_PARAMETERS, PHYSICS_PARTS, physics_parameters

PRESSURE_SCALE_PA = 1e5  # z holds pressure differences in bar
MASS_FLOW_SCALE_KG_S = 1e-3  # the chain flow and the mass balances in g/s

# The paper's health vector h0 ... h6 (True = nominal).
HEALTH_VARIABLES = ("motor", "sensor", "pump", "prv", "fmu", "bypass_valve", "reservoir")


@dataclass(frozen=True)
class Physics:
    """The optional physics parts switched on (docs/model.md#optional-physics); all off is the reference.

    `temperature`: Jet A properties of the fuel temperature (a parameter, so a mission profile is a
    parameter schedule), logged as `T_Fuel`; `cavitation`: the pump's filling against its inlet's
    NPSH margin, with an inlet strainer; `drive`: a permanent-magnet motor under a PI speed loop
    turns the pump in place of the imposed speed, logged as `I_Motor` and `V_Motor`."""

    temperature: bool = False
    cavitation: bool = False
    drive: bool = False

    @property
    def parts(self) -> tuple[str, ...]:
        return tuple(part for part in PHYSICS_PARTS if getattr(self, part))

    @classmethod
    def of(cls, parts) -> Physics:
        """From part names (e.g. a scenario's `[physics]` keys set true); ParameterError for others."""
        parts = tuple(parts)
        unknown = [p for p in parts if p not in PHYSICS_PARTS]
        if unknown:
            raise ParameterError(f"unknown physics part {unknown[0]!r}; parts: {', '.join(PHYSICS_PARTS)}")
        return cls(**{p: True for p in parts})


REFERENCE_PHYSICS = Physics()


def declare_circuit(b: ModelBuilder, physics: Physics = REFERENCE_PHYSICS) -> None:
    """Declare the circuit into `b`: variables, topology, equations, logged outputs; the reference
    with every physics part off (the same expressions, so the same numbers bit for bit)."""
    b.health_variables(HEALTH_VARIABLES)
    v = _variables(b)
    if physics.drive:
        _drive_states(b, v)
    prm = _fluid(b, v, physics)
    rho = _nodes(b, v, prm)
    flows = _branches(b, v, rho, prm, physics)
    _equations(b, v, flows)
    if physics.drive:
        _drive(b, v, prm)
    _outputs(b, v, rho, flows, physics)


def _drive_states(b: ModelBuilder, v: dict[str, ca.SX]) -> None:
    """With the drive (docs/model.md#electric-drive) the speed input is the loop's command and the pump turns at the
    rotor's speed, a state, as does the PI loop's integral term."""
    v["speed_command"] = v["speed"]
    v["speed"] = b.state("shaft_speed", "rad/s", "pump shaft and rotor speed", "13.3", fast=True)
    v["integral_current"] = b.state(
        "speed_loop_integral", "A", "the speed loop's integral term, k_i int e dt", "13.3", fast=True
    )


def _drive(b: ModelBuilder, v: dict[str, ca.SX], prm: Mapping[str, ca.SX]) -> None:
    """The motor's torque balance under the PI speed loop (docs/model.md#electric-drive):
    J w' = k_t i - T_pump - T_f."""
    w, error = v["speed"], v["speed_command"] - v["speed"]
    current = prm["speed_loop_kp"] * error + v["integral_current"]
    torque = c.motor_torque(current, prm["motor_torque_constant"])
    load = c.pump_shaft_torque(v["pump_gain"], prm["pump_displacement"], prm["pump_mechanical_efficiency"])
    friction = c.bearing_friction_torque(
        w, prm["bearing_viscous_friction"], prm["bearing_coulomb_friction"], prm["coulomb_smoothing_speed"]
    )
    b.ode("shaft_speed", (torque - load - friction) / prm["rotor_inertia"], initial=0)
    b.ode("speed_loop_integral", prm["speed_loop_ki"] * error, initial=0)
    v["motor_current"] = current
    v["motor_voltage"] = c.motor_voltage(current, w, prm["motor_resistance"], prm["motor_torque_constant"])
    for name, value in (("current", current), ("voltage", v["motor_voltage"]), ("motor_torque", torque),
                        ("pump_torque", load), ("friction_torque", friction)):  # fmt: skip
        b.quantity("drive", name, value)


def _fluid(b: ModelBuilder, v: dict[str, ca.SX], physics: Physics) -> Mapping[str, ca.SX]:
    """The parameters as the laws see them: with the temperature part, the liquid density, viscosity
    and bulk modulus are the fuel's at its temperature (docs/model.md#fuel-temperature), which every law
    then uses."""
    prm = b.prm
    if not physics.temperature:
        v["vapour_pressure"] = prm["vapour_pressure"] if physics.cavitation else None
        return prm
    temperature = prm["fuel_temperature"]
    derived = {**prm, **fluid.fuel_at_temperature(temperature, prm)}
    # laminar pump leakage goes as 1/mu: the registry's fluid is the reference's (docs/model.md#gear-pump)
    v["leak_scale"] = (prm["liquid_density"] * prm["kinematic_viscosity"]) / (
        derived["liquid_density"] * derived["kinematic_viscosity"]
    )
    v["vapour_pressure"] = fluid.fuel_vapour_pressure(temperature, prm)
    return derived


def _variables(b: ModelBuilder) -> dict[str, ca.SX]:
    """The state, the algebraic unknowns and the inputs, as SI expressions (docs/model.md#variables)."""
    scaled = {"unit": "bar", "scale": PRESSURE_SCALE_PA, "section": "6.1"}
    return {
        "volume": b.state("tank_volume", "m^3", "liquid volume in the combustion tank", "4.9"),
        "dp_pump": b.algebraic("dp_pump", description="pressure gain of the pump, p_P - p_T", **scaled),
        "dp_fmu": b.algebraic("dp_fmu", description="drop across the FMU, p_P - p_F", **scaled),
        "dp_sov": b.algebraic("dp_sov", description="drop across the shut-off valve, p_F - p_S", **scaled),
        "dp_inj": b.algebraic("dp_injector", description="drop across the injector, p_S - p_C", **scaled),
        "m_chain": b.algebraic(
            "chain_mass_flow",
            "g/s",
            "mass flow FMU -> shut-off -> injector -> check valve",
            "6.1",
            MASS_FLOW_SCALE_KG_S,
        ),
        "speed": b.input("motor_speed", "rad/s", "pump shaft speed, noise included", "5.2"),
        "throttle": b.input("throttle", "1", "pilot throttle, the FMU opening command", "5.1"),
    }


def _nodes(b: ModelBuilder, v: dict[str, ca.SX], prm: Mapping[str, ca.SX]) -> dict[str, ca.SX]:
    """Declare the nodes; their absolute pressures (quantity `pressures`) and densities (`densities`)."""
    # Boundaries from parameters and the tank; internal nodes from the drops in z.
    p_T = prm["boost_pressure"]
    p_P = p_T + v["dp_pump"]
    p_F = p_P - v["dp_fmu"]
    p_S = p_F - v["dp_sov"]
    p_C = p_S - v["dp_inj"]
    v["rho_chamber"] = mixture_density(prm["chamber_pressure"], prm)
    p_TI = c.tank_inlet_pressure(
        v["volume"],
        prm["chamber_pressure"],
        v["rho_chamber"],
        prm["gravity"],
        prm["tank_area"],
        prm["tank_inlet_height"],
    )
    pressure = {"T": p_T, "ATM": prm["atmospheric_pressure"], "P": p_P, "F": p_F, "S": p_S, "C": p_C, "TI": p_TI}
    # One density per node (docs/model.md#fluid-properties), shared by every law and sensor that needs it.
    rho = {node: mixture_density(value, prm) for node, value in pressure.items()}
    for node, value in pressure.items():
        b.quantity("pressures", node, value)
    for node in ("T", "ATM", "P", "F", "S", "C"):
        b.quantity("densities", node, rho[node])
    v["p_TI"] = p_TI
    b.node("T", "boundary", "boost reservoir, pump inlet", "reservoir", pressure_parameter="boost_pressure")
    b.node("ATM", "boundary", "atmosphere at the relief valve outlet", pressure_parameter="atmospheric_pressure")
    b.node("P", "internal", "pump discharge")
    b.node("F", "internal", "FMU outlet, shut-off valve inlet")
    b.node("S", "internal", "shut-off valve outlet, injector inlet")
    b.node("C", "internal", "injector outlet, check valve inlet")
    b.node("TI", "boundary", "combustion tank inlet: chamber pressure plus the liquid head")
    return rho


def _branches(
    b: ModelBuilder, v: dict[str, ca.SX], rho: dict[str, ca.SX], prm: Mapping[str, ca.SX], physics: Physics
) -> dict[str, object]:
    """Declare the branches with their mass flows (docs/model.md#orifice-law, #check-valve); the series
    orifices' law arguments."""

    def orifice_args(a: str, b_: str, area, cd):
        """The orifice law's arguments between nodes a and b_ (mean density, docs/model.md#orifice-law)."""
        return area, cd, (rho[a] + rho[b_]) / 2, prm["kinematic_viscosity"], prm["critical_reynolds"]

    def area_of(opening, prefix: str):
        return c.opening_area(
            opening, prm[f"{prefix}_area_max"], prm[f"{prefix}_leak_area"], prm[f"{prefix}_smoothing"]
        )

    def relief_valve(a: str, b_: str, dp, prefix: str):
        opening = c.pressure_opening(dp, prm[f"{prefix}_set_pressure"], prm[f"{prefix}_pressure_range"])
        return c.orifice_mass_flow(dp, *orifice_args(a, b_, area_of(opening, prefix), prm["discharge_coefficient"]))

    def linear_orifice_args(a: str, b_: str, position_m, prefix: str):
        opening = c.position_opening(position_m, 0, prm[f"{prefix}_stroke"])
        return orifice_args(a, b_, area_of(opening, prefix), prm["discharge_coefficient"])

    p_T, p_atm, dp_pump = prm["boost_pressure"], prm["atmospheric_pressure"], v["dp_pump"]
    pump_density = (rho["T"] + rho["P"]) / 2
    p_inlet, filling = p_T, None
    if physics.cavitation:
        # docs/model.md#cavitation: the strainer and the required suction pressure both go as speed squared
        speed_ratio_sq = (v["speed"] / prm["pump_speed_nominal"]) ** 2
        p_inlet = p_T - prm["inlet_filter_drop_nominal"] * speed_ratio_sq
        margin = p_inlet - v["vapour_pressure"] - prm["npsh_required_nominal"] * speed_ratio_sq
        filling = c.cavitation_filling(margin, prm["cavitation_pressure_range"])
        b.quantity("pump_inlet", "pressure", p_inlet)
        b.quantity("pump_inlet", "filling", filling)
    v["pump_gain"] = (p_T + dp_pump) - p_inlet if physics.cavitation else dp_pump
    f = {
        "pump": c.pump_mass_flow(
            p_inlet,
            p_T + dp_pump,
            v["speed"],
            prm["pump_displacement"],
            prm["pump_eta_vol"],
            prm["pump_speed_nominal"],
            prm["pump_pressure_nominal"],
            pump_density,
            v.get("leak_scale"),
            filling,
        ),
        "bypass": relief_valve("P", "T", dp_pump, "bypass"),
        "prv": relief_valve("P", "ATM", (p_T - p_atm) + dp_pump, "prv"),
        "fmu_args": linear_orifice_args("P", "F", v["throttle"] * prm["fmu_position_per_throttle"], "fmu"),
        "sov_args": linear_orifice_args("F", "S", prm["sov_position"], "sov"),
        "inj_args": orifice_args("S", "C", prm["injector_area"], prm["injector_discharge_coefficient"]),
    }
    dp_cv = (p_T - v["p_TI"]) + dp_pump - v["dp_fmu"] - v["dp_sov"] - v["dp_inj"]
    cv_opening = c.pressure_opening(dp_cv, prm["cv_crack_pressure"], prm["cv_open_pressure"] - prm["cv_crack_pressure"])
    f["check_valve"] = c.orifice_mass_flow(
        dp_cv, *orifice_args("C", "TI", area_of(cv_opening, "cv"), prm["discharge_coefficient"])
    )
    # What each series orifice passes at these drops (the forward law; equal to m_chain on the solution).
    for name, dp in (("fmu", v["dp_fmu"]), ("sov", v["dp_sov"]), ("injector", v["dp_inj"])):
        f[name] = c.orifice_mass_flow(dp, *f[f"{name[:3]}_args"])
    for name, a, b_, health, description, section in (
        ("pump", "T", "P", "pump", "main gear pump, fixed displacement", "4.3"),
        ("bypass", "P", "T", "bypass_valve", "bypass valve (pressure regulator)", "4.6"),
        ("prv", "P", "ATM", "prv", "200 bar pressure-relief valve", "4.6"),
        ("fmu", "P", "F", "fmu", "fuel metering unit, opened by the throttle", "4.5"),
        ("sov", "F", "S", None, "shut-off valve, held open", "4.5"),
        ("injector", "S", "C", None, "injector nozzle", "4.4"),
        ("check_valve", "C", "TI", None, "check valve into the combustion tank", "4.7"),
    ):
        b.branch(name, a, b_, health, f[name], description, section)
    return f


def _equations(b: ModelBuilder, v: dict[str, ca.SX], f: dict[str, object]) -> None:
    """The tank's ODE and the five algebraic equations (docs/model.md#equations)."""
    prm, m_chain = b.prm, v["m_chain"]
    b.ode("tank_volume", f["check_valve"] / v["rho_chamber"], initial=prm["tank_level_initial"] * prm["tank_area"])
    # Node P and the check valve balance mass [g/s]; each series orifice passes the chain flow, written
    # as its drop [bar] through the inverse law (docs/model.md#equations).
    mass = {"unit": "g/s", "scale": MASS_FLOW_SCALE_KG_S, "section": "6.2"}
    drop = {"unit": "bar", "scale": PRESSURE_SCALE_PA, "section": "6.2"}
    balance = f["pump"] - f["bypass"] - f["prv"] - m_chain
    b.equation("node_P", balance, description="pump = bypass + PRV + chain", **mass)
    for name, dp, args, description in (
        ("fmu", v["dp_fmu"], f["fmu_args"], "FMU passes the chain flow"),
        ("sov", v["dp_sov"], f["sov_args"], "shut-off valve passes it"),
        ("injector", v["dp_inj"], f["inj_args"], "injector passes it"),
    ):
        b.equation(name, dp - c.orifice_pressure_drop(m_chain, *args), description=description, **drop)
    b.equation("check_valve", f["check_valve"] - m_chain, description="check valve passes the chain flow", **mass)


def _outputs(
    b: ModelBuilder, v: dict[str, ca.SX], rho: dict[str, ca.SX], f: dict[str, object], physics: Physics
) -> None:
    """The logged signals, in the reference's order and units (docs/model.md#logged-outputs).

    Pressures are sums of the drops in z (never differences of absolute pressures), flows the branch
    mass flow over the density at the sensor's node.
    """

    def pressure_sensor(node: str, rectified: bool = False) -> Sensor:
        return Sensor("pressure", node=node, reference="T", rectified=rectified)

    def flow_sensor(branch: str, node: str) -> Sensor:
        return Sensor("flow", node=node, branch=branch)

    dp_pump, dp_fmu, dp_sov, dp_inj = v["dp_pump"], v["dp_fmu"], v["dp_sov"], v["dp_inj"]
    for name, unit, expression, description, sensor in (
        ("p_Pump", "Pa", ca.fabs(dp_pump), "|p_P - p_T| (the reference's Abs block)", pressure_sensor("P", True)),
        ("p_FMU", "Pa", dp_pump - dp_fmu, "p_F - p_T", pressure_sensor("F")),
        ("p_Shut", "Pa", dp_pump - dp_fmu - dp_sov, "p_S - p_T", pressure_sensor("S")),
        ("p_Combustion", "Pa", dp_pump - dp_fmu - dp_sov - dp_inj, "p_C - p_T", pressure_sensor("C")),
        ("Flow_PRV", "m^3/s", f["prv"] / rho["ATM"], "relief valve flow at ATM", flow_sensor("prv", "ATM")),
        ("Flow_Bypass", "m^3/s", f["bypass"] / rho["T"], "bypass flow at T", flow_sensor("bypass", "T")),
        ("Flow_Pump", "m^3/s", f["pump"] / rho["P"], "pump flow at P", flow_sensor("pump", "P")),
        ("Flow_Engine1", "m^3/s", f["fmu"] / rho["P"], "FMU flow at its inlet P", flow_sensor("fmu", "P")),
        ("Flow_Engine2", "m^3/s", f["fmu"] / rho["F"], "FMU flow at its outlet F", flow_sensor("fmu", "F")),
        (
            "Flow_Engine3",
            "m^3/s",
            f["injector"] / rho["S"],
            "injector flow at its inlet S",
            flow_sensor("injector", "S"),
        ),
        (
            "Flow_Engine4",
            "m^3/s",
            f["injector"] / rho["C"],
            "injector flow at its outlet C",
            flow_sensor("injector", "C"),
        ),
        (
            "RPM_Motor",
            "rad/s",
            v["speed"],
            "motor speed, noise included (rad/s)" if not physics.drive else "rotor speed of the drive (rad/s)",
            Sensor("input", source="motor_speed") if not physics.drive else Sensor("state", source="shaft_speed"),
        ),
        (
            "Signal_Throttle",
            "m",
            v["throttle"] * b.prm["fmu_position_per_throttle"],
            "FMU spool position commanded by the throttle",
            Sensor("input", source="throttle"),
        ),
    ):
        b.output(name, unit, expression, description, sensor, section="7")
    if physics.temperature:
        temperature = b.prm["fuel_temperature"]
        b.output("T_Fuel", "K", temperature, "fuel temperature", Sensor("input", source="fuel_temperature"), "13.1")
    if physics.drive:
        b.output("I_Motor", "A", v["motor_current"], "motor current", Sensor("motor", source="shaft_speed"), "13.3")
        b.output("V_Motor", "V", v["motor_voltage"], "motor voltage", Sensor("motor", source="shaft_speed"), "13.3")


def build_circuit(*extensions: Extension, physics: Physics = REFERENCE_PHYSICS) -> Model:
    """The circuit frozen into a `Model` (built once per process), with the `physics` parts on
    (their parameters appended to p, registry order) and `extensions` applied. The models without
    extensions (the reference and each of the 8 combinations of parts) are kept for the process, so
    each is one object (models compare by identity); extended ones, the last 8."""
    return _extended(extensions, physics) if extensions else _with_parts(physics)


@functools.cache
def _with_parts(physics: Physics) -> Model:
    return _build((), physics)


@functools.lru_cache(maxsize=8)
def _extended(extensions: tuple[Extension, ...], physics: Physics) -> Model:
    return _build(extensions, physics)


def _build(extensions: tuple[Extension, ...], physics: Physics) -> Model:
    names = [p.name for p in MODEL_PARAMETERS + physics_parameters(physics.parts)]
    builder = ModelBuilder("fuel_circuit", names)
    declare_circuit(builder, physics)
    for extension in extensions:
        extension(builder)
    return builder.build()


REFERENCE = build_circuit()
SIGNAL_NAMES = REFERENCE.signal_names
SIGNAL_UNITS = REFERENCE.signal_units
INPUT_SIGNALS = REFERENCE.input_signals  # RPM_Motor, Signal_Throttle
BRANCH_NAMES = tuple(branch.name for branch in REFERENCE.branches)
