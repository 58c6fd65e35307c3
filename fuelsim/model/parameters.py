"""The parameter registry: every number of the model, named, with unit, default, range and source.

Values never live inside component code (docs/model.md#component-equations, parameter table). A
`ParameterSet` is an immutable
mapping from names to values in the registry's units; faults, per-run draws and `--set` each return a
new set, so nothing leaks from one run into the next.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from fuelsim.checks import check_number
from fuelsim.errors import ParameterError


@dataclass(frozen=True)
class Parameter:
    """One named constant of the model or of its inputs.

    `role` is "model" for entries of the DAE parameter vector p, "input" for numbers that shape the
    input signals (motor ramp, noise) and "physics" for the entries an optional physics part adds to
    p when it is on (`part`: temperature, cavitation; docs/model.md#optional-physics). `drawn` marks the
    values drawn afresh for every run. `group` is the component (or the fluid, or the inputs) it
    belongs to.
    """

    name: str
    unit: str
    default: float
    lower: float
    upper: float
    description: str
    section: str
    role: str = "model"
    drawn: bool = False
    group: str = ""
    part: str = ""

    def check(self, value: float) -> float:
        """Return `value` as float, or raise ParameterError naming the value and the allowed range."""
        return check_number(self.name, value, self.lower, self.upper, self.unit)


@dataclass(frozen=True)
class ParameterGroup:
    """The parameters of one component (PyBaMM's parameter groups): name, what it is, its entries."""

    name: str
    description: str
    parameters: tuple[Parameter, ...]


def _group(name: str, description: str, *entries: tuple, part: str = "") -> ParameterGroup:
    """A group from rows (name, unit, default, lower, upper, description, section[, role[, drawn]]);
    a physics part's group has role "physics" throughout."""
    rows = tuple(row if not part else (*row[:7], "physics") for row in entries)
    return ParameterGroup(
        name, description, tuple(Parameter(*row[:7], *row[7:], group=name, part=part) for row in rows)
    )


# Order matters: it is the order of the DAE parameter vector p. Sections refer to docs/model.md.
GROUPS: tuple[ParameterGroup, ...] = (
    _group(
        "fluid",
        "Isothermal Liquid Properties block",
        ("liquid_density", "kg/m^3", 784.0, 500.0, 1200.0, "liquid density at p_atm, no air", "3"),
        ("bulk_modulus", "Pa", 1.5e9, 1e8, 1e10, "isothermal liquid bulk modulus", "3"),
        ("kinematic_viscosity", "m^2/s", 9.6e-7, 1e-8, 1e-4, "kinematic viscosity (constant)", "3"),
        ("atmospheric_pressure", "Pa", 101325.0, 5e4, 1.2e5, "atmospheric pressure (absolute)", "3"),
        ("air_fraction", "1", 0.005, 0.0, 0.5, "entrained air volume fraction at p_atm", "3"),
        ("air_polytropic_index", "1", 1.0, 1.0, 1.4, "polytropic index of the entrained air", "3"),
        ("air_density", "kg/m^3", 1.225, 0.1, 10.0, "air density at p_atm", "3"),
        ("min_pressure", "Pa", 1.0, 0.0, 1e4, "lower guard on pressure in the density law", "3"),
        ("gravity", "m/s^2", 9.81, 9.0, 10.0, "gravitational acceleration", "4.9"),
    ),
    _group(
        "orifice_law",
        "the orifice law shared by every orifice and valve",
        ("critical_reynolds", "1", 150.0, 1.0, 1e4, "laminar/turbulent transition Reynolds number", "4.1"),
        ("discharge_coefficient", "1", 0.64, 0.1, 1.0, "C_d of FMU, shut-off and valves", "4.1"),
    ),
    _group(
        "pump",
        "Fixed-Displacement Pump (IL), analytical leakage",
        ("pump_displacement", "m^3/rev", 40.7e-6, 1e-6, 2e-4, "pump displacement per revolution", "4.3"),
        ("pump_speed_nominal", "rad/s", 628.32, 1.0, 5000.0, "nominal shaft speed", "4.3"),
        ("pump_pressure_nominal", "Pa", 1.55e6, 1e4, 1e8, "nominal pressure gain", "4.3"),
        ("pump_eta_vol", "1", 0.9093, 0.5, 1.0, "volumetric efficiency at nominal", "4.3", "model", True),
    ),
    _group(
        "bypass",
        "bypass valve: pressure-differential relief valve P -> T",
        ("bypass_set_pressure", "Pa", 6.7e6, 1e5, 5e7, "bypass set pressure differential", "4.6"),
        ("bypass_pressure_range", "Pa", 3.45e5, 1e3, 1e7, "bypass regulation range", "4.6"),
        ("bypass_area_max", "m^2", 157e-6, 1e-7, 1e-3, "bypass open area (healthy 157 mm^2)", "4.6"),
        ("bypass_leak_area", "m^2", 1e-8, 1e-12, 1e-5, "bypass closed (leakage) area", "4.6"),
        ("bypass_smoothing", "1", 0.01, 0.0, 1.0, "bypass opening smoothing factor", "4.2"),
    ),
    _group(
        "prv",
        "pressure-relief valve P -> ATM",
        ("prv_set_pressure", "Pa", 2.0e7, 1e5, 1e8, "PRV set pressure differential", "4.6"),
        ("prv_pressure_range", "Pa", 1e5, 1e3, 1e7, "PRV regulation range", "4.6"),
        ("prv_area_max", "m^2", 1e-4, 1e-7, 1e-3, "PRV open area", "4.6"),
        ("prv_leak_area", "m^2", 1e-8, 1e-12, 1e-4, "PRV closed (leakage) area", "4.6"),
        ("prv_smoothing", "1", 0.01, 0.0, 1.0, "PRV opening smoothing factor", "4.2"),
    ),
    _group(
        "fmu",
        "fuel metering unit: linear variable orifice P -> F",
        ("fmu_area_max", "m^2", 1e-4, 1e-7, 1e-3, "FMU open area", "4.5"),
        ("fmu_leak_area", "m^2", 1e-8, 1e-12, 1e-5, "FMU closed (leakage) area", "4.5"),
        ("fmu_stroke", "m", 1e-3, 1e-6, 1.0, "FMU travel from closed to open", "4.5"),
        ("fmu_smoothing", "1", 0.1, 0.0, 1.0, "FMU opening smoothing factor", "4.2"),
        ("fmu_position_per_throttle", "m", 1e-3, 1e-6, 1.0, "FMU spool position at throttle 1", "4.5"),
    ),
    _group(
        "sov",
        "shut-off valve: linear variable orifice F -> S, held open",
        ("sov_area_max", "m^2", 1e-4, 1e-7, 1e-3, "shut-off valve open area", "4.5"),
        ("sov_leak_area", "m^2", 1e-8, 1e-12, 1e-5, "shut-off valve closed area", "4.5"),
        ("sov_stroke", "m", 1e-3, 1e-6, 1.0, "shut-off valve travel", "4.5"),
        ("sov_smoothing", "1", 0.05, 0.0, 1.0, "shut-off valve smoothing factor", "4.2"),
        ("sov_position", "m", 1.0, 0.0, 10.0, "shut-off valve position command", "4.5"),
    ),
    _group(
        "injector",
        "injector nozzle: constant orifice S -> C",
        ("injector_area", "m^2", 24.8427e-6, 1e-6, 1e-4, "injector nozzle area", "4.4", "model", True),
        ("injector_discharge_coefficient", "1", 0.7, 0.1, 1.0, "injector C_d", "4.4"),
    ),
    _group(
        "check_valve",
        "check valve: pressure-differential valve C -> TI",
        ("cv_crack_pressure", "Pa", 1e5, 0.0, 1e7, "check valve cracking pressure differential", "4.7"),
        ("cv_open_pressure", "Pa", 3e5, 1.0, 1e7, "check valve fully-open pressure differential", "4.7"),
        ("cv_area_max", "m^2", 1e-4, 1e-7, 1e-3, "check valve open area", "4.7"),
        ("cv_leak_area", "m^2", 1e-10, 1e-14, 1e-5, "check valve closed area", "4.7"),
        ("cv_smoothing", "1", 0.01, 0.0, 1.0, "check valve opening smoothing factor", "4.2"),
    ),
    _group(
        "tank",
        "combustion chamber tank with hydrostatic head",
        ("chamber_pressure", "Pa", 1.27502e6, 2e5, 5e6, "combustion tank pressure (absolute)", "4.9", "model", True),
        ("tank_area", "m^2", 1.0, 1e-3, 100.0, "tank cross-section", "4.9"),
        ("tank_inlet_height", "m", 0.1, 0.0, 10.0, "tank inlet height above the bottom", "4.9"),
        ("tank_level_initial", "m", 5.0, 0.2, 10.0, "initial liquid level (sets V(0))", "4.9"),
    ),
    _group(
        "reservoir",
        "boost reservoir: ideal pressure source at node T",
        ("boost_pressure", "Pa", 2e5, 2e4, 2e6, "boost reservoir pressure (absolute)", "4.8"),
    ),
    # Optional physics (docs/model.md#optional-physics): in p only when their part is on.
    _group(
        "fuel_temperature",
        "Jet A / Jet A-1 properties against the fuel temperature (docs/model.md#fuel-temperature)",
        ("fuel_temperature", "K", 288.15, 223.15, 343.15, "fuel temperature (-50 ... +70 degC)", "13.1"),
        ("fuel_density_0c", "kg/m^3", 822.1, 700.0, 900.0, "liquid density at 0 degC (linear law)", "13.1"),
        ("fuel_density_slope", "kg/(m^3*K)", -0.6918, -1.5, 0.0, "liquid density change per kelvin", "13.1"),
        ("walther_a", "1", 9.6472, 5.0, 15.0, "Walther (ASTM D341) constant A of the viscosity", "13.1"),
        ("walther_b", "1", 4.081, 2.0, 7.0, "Walther (ASTM D341) slope B of the viscosity", "13.1"),
        ("vapour_pressure_a", "1", 21.2809, 10.0, 30.0, "vapour pressure ln p_v = a - b/T: a (p_v in Pa)", "13.1"),
        ("vapour_pressure_b", "K", 4551.45, 1000.0, 10000.0, "vapour pressure ln p_v = a - b/T: b", "13.1"),
        ("fuel_bulk_modulus_0c", "Pa", 1.3e9, 1e8, 1e10, "isothermal liquid bulk modulus at 0 degC", "13.1"),
        ("fuel_bulk_modulus_slope", "1/K", 5.516e-3, 0.0, 0.05, "bulk modulus fall per kelvin (Tait form)", "13.1"),
        part="temperature",
    ),
    _group(
        "pump_inlet",
        "cavitation at the pump inlet: NPSH margin and inlet strainer (docs/model.md#cavitation)",
        ("vapour_pressure", "Pa", 315.7, 0.0, 1e5, "fuel vapour pressure (without the temperature part)", "13.2"),
        ("npsh_required_nominal", "Pa", 3e4, 0.0, 5e5, "required suction pressure (NPSH) at nominal speed", "13.2"),
        ("cavitation_pressure_range", "Pa", 5e4, 1e3, 5e5, "margin over which the pump's filling falls to 0", "13.2"),
        ("inlet_filter_drop_nominal", "Pa", 0.0, 0.0, 5e5, "inlet strainer drop at nominal speed (clean: 0)", "13.2"),
        part="cavitation",
    ),
    _group(
        "drive",
        "permanent-magnet motor, bearings and PI speed loop turning the pump (docs/model.md#electric-drive)",
        ("motor_torque_constant", "N*m/A", 0.8, 0.05, 5.0, "torque constant k_t (= back-emf constant k_e)", "13.3"),
        ("motor_resistance", "ohm", 0.1, 1e-3, 10.0, "winding resistance (phase-equivalent)", "13.3"),
        ("rotor_inertia", "kg*m^2", 1.0, 1e-3, 2.0, "rotor inertia of motor and pump", "13.3"),
        ("bearing_viscous_friction", "N*m*s/rad", 2e-3, 0.0, 0.1, "viscous bearing friction", "13.3"),
        ("bearing_coulomb_friction", "N*m", 0.5, 0.0, 20.0, "Coulomb bearing friction", "13.3"),
        ("coulomb_smoothing_speed", "rad/s", 10.0, 1e-3, 100.0, "speed over which the Coulomb sign turns", "13.3"),
        ("pump_mechanical_efficiency", "1", 0.9, 0.3, 1.0, "pump mechanical efficiency (torque)", "13.3"),
        ("speed_loop_kp", "A*s/rad", 3.5, 0.0, 100.0, "speed loop proportional gain", "13.3"),
        ("speed_loop_ki", "A/rad", 5.0, 0.0, 1000.0, "speed loop integral gain", "13.3"),
        part="drive",
    ),
    _group(
        "motor",
        "motor speed command and its band-limited noise (inputs, not in p)",
        ("motor_ramp_start", "s", 5.0, 0.0, 30.0, "motor ramp start time", "5.2", "input"),
        ("motor_ramp_rate", "rad/s^2", 500.0, 1.0, 1e5, "motor ramp rate", "5.2", "input"),
        ("motor_speed_max", "rad/s", 628.32, 0.0, 2000.0, "motor speed saturation", "5.2", "input"),
        ("noise_start", "s", 5.01, 0.0, 30.0, "noise switch-on time", "5.2", "input"),
        ("noise_power", "(rad/s)^2*s", 0.05, 0.0, 10.0, "band-limited white noise power", "5.2", "input"),
    ),
)
PARAMETERS: tuple[Parameter, ...] = tuple(p for group in GROUPS for p in group.parameters)

BY_NAME: Mapping[str, Parameter] = MappingProxyType({p.name: p for p in PARAMETERS})
MODEL_PARAMETERS: tuple[Parameter, ...] = tuple(p for p in PARAMETERS if p.role == "model")
PHYSICS_PARTS = ("temperature", "cavitation", "drive")


def physics_parameters(parts) -> tuple[Parameter, ...]:
    """The parameters the physics `parts` add to p, in registry order."""
    return tuple(p for p in PARAMETERS if p.role == "physics" and p.part in tuple(parts))


def lookup(name: str) -> Parameter:
    """The registry entry `name`, or ParameterError listing the known names."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ParameterError(f"unknown parameter {name!r}; known: {', '.join(BY_NAME)}") from None


class ParameterSet(Mapping[str, float]):
    """An immutable, validated assignment of a value to every registered parameter."""

    __slots__ = ("_values",)

    def __init__(self, overrides: Mapping[str, float] | None = None):
        values = {p.name: p.default for p in PARAMETERS}
        for name, value in (overrides or {}).items():
            values[name] = lookup(name).check(value)
        self._values = MappingProxyType(values)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        changed = {k: v for k, v in self._values.items() if v != BY_NAME[k].default}
        return f"ParameterSet({changed})"

    def with_values(self, **overrides: float) -> ParameterSet:
        """A new set with `overrides` applied; this one is unchanged."""
        return ParameterSet({**self._values, **overrides})

    def model_vector(self) -> list[float]:
        """The DAE parameter vector p, in registry order."""
        return [self._values[p.name] for p in MODEL_PARAMETERS]

    def vector(self, names) -> list[float]:
        """The values of `names` in that order (a variant model's `parameter_names`)."""
        return [self._values[name] for name in names]


DEFAULTS = ParameterSet()


def markdown_table() -> str:
    """The registry as the Markdown table of docs/model.md#component-equations, one block of rows per group.

    The docs carry this table verbatim (a test holds them equal); `python -m fuelsim.model.parameters`
    prints it after a registry change.
    """
    rows = ["| group | name | unit | default | range | drawn | meaning | § |", "|---|---|---|---|---|---|---|---|"]
    for group in GROUPS:
        for p in group.parameters:
            rows.append(
                f"| {group.name} | `{p.name}` | {p.unit} | {p.default:g} | {p.lower:g} … {p.upper:g} | "
                f"{'yes' if p.drawn else ''} | {p.description} | {p.section} |"
            )
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(markdown_table(), end="")
