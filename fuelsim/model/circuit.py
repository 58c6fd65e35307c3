"""The fuel circuit assembled from its components into one semi-explicit DAE (docs/model.md section 6).

    x' = f(x, z, u, p),   0 = g(x, z, u, p)

x = tank liquid volume [m^3]; z = pressure drops across the pump and the three series orifices in
bar, (p_P - p_T, p_P - p_F, p_F - p_S, p_S - p_C): near zero when no fuel flows, so the solver's
absolute tolerance, not a fraction of the ~2 bar line pressure, governs them; u = (motor speed
[rad/s], throttle [1]); p = every model parameter of the registry, in registry order. g is the mass
balance of each node in g/s. `build_circuit()` returns a frozen `Circuit` whose CasADi functions
have fixed signatures; fault modes and per-run draws are values of p, never another model.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca

from fuelsim.model import components as c
from fuelsim.model.fluid import mixture_density
from fuelsim.model.parameters import MODEL_PARAMETERS

PRESSURE_SCALE_PA = 1e5  # z holds pressure differences in bar
MASS_FLOW_SCALE_KG_S = 1e-3  # g is the node mass balance in g/s

STATE_NAMES = ("tank_volume",)
STATE_UNITS = ("m^3",)
ALGEBRAIC_NAMES = ("dp_pump", "dp_fmu", "dp_sov", "dp_injector")
ALGEBRAIC_UNITS = ("bar",) * 4
INPUT_NAMES = ("motor_speed", "throttle")
INPUT_UNITS = ("rad/s", "1")
BRANCH_NAMES = ("pump", "bypass", "prv", "fmu", "sov", "injector", "check_valve")

# The logged signals, in the reference's order and units (section 7).
SIGNAL_NAMES = (
    "p_Pump",
    "p_FMU",
    "p_Shut",
    "p_Combustion",
    "Flow_PRV",
    "Flow_Bypass",
    "Flow_Pump",
    "Flow_Engine1",
    "Flow_Engine2",
    "Flow_Engine3",
    "Flow_Engine4",
    "RPM_Motor",
    "Signal_Throttle",
)
SIGNAL_UNITS = ("Pa",) * 4 + ("m^3/s",) * 7 + ("rad/s", "m")


@dataclass(frozen=True)
class Circuit:
    """The frozen DAE and its named functions. Build it with `build_circuit()`.

    Functions (all SX, inputs x, z, u, p unless noted):
      dae        -> (ode, alg)                  the semi-explicit DAE, alg scaled to g/s
      signals    -> 13 logged signals           section 7, before any sensor fault
      mass_flows -> 7 branch mass flows [kg/s]  pump, bypass, prv, fmu, sov, injector, check valve
      densities  -> rho at T, ATM, P, F, S, C   [kg/m^3], the sensor densities of section 4.10
      initial_state(p) -> x0                    V(0) = initial level x tank area
    """

    x: ca.SX
    z: ca.SX
    u: ca.SX
    p: ca.SX
    ode: ca.SX
    alg: ca.SX
    dae: ca.Function
    signals: ca.Function
    mass_flows: ca.Function
    densities: ca.Function
    initial_state: ca.Function
    parameter_names: tuple[str, ...]

    @property
    def sizes(self) -> dict[str, int]:
        return {"x": self.x.numel(), "z": self.z.numel(), "u": self.u.numel(), "p": self.p.numel()}


@functools.lru_cache(maxsize=1)
def build_circuit() -> Circuit:
    """Assemble the circuit of docs/model.md section 2 and freeze it (built once per process)."""
    names = tuple(p.name for p in MODEL_PARAMETERS)
    p = ca.SX.sym("p", len(names))
    prm = {name: p[i] for i, name in enumerate(names)}
    x = ca.SX.sym("x", 1)
    z = ca.SX.sym("z", 4)
    u = ca.SX.sym("u", 2)

    volume = x[0]
    speed, throttle = u[0], u[1]
    p_T = prm["boost_pressure"]
    p_P = p_T + z[0] * PRESSURE_SCALE_PA
    p_F = p_P - z[1] * PRESSURE_SCALE_PA
    p_S = p_F - z[2] * PRESSURE_SCALE_PA
    p_C = p_S - z[3] * PRESSURE_SCALE_PA
    p_atm = prm["atmospheric_pressure"]

    def rho(pressure):
        return mixture_density(pressure, prm)

    def orifice(p_a, p_b, area, cd):
        mean_density = (rho(p_a) + rho(p_b)) / 2
        return c.orifice_mass_flow(
            p_a, p_b, area, cd, mean_density, prm["kinematic_viscosity"], prm["critical_reynolds"]
        )

    def relief_valve(p_a, p_b, prefix):
        opening = c.pressure_opening(p_a - p_b, prm[f"{prefix}_set_pressure"], prm[f"{prefix}_pressure_range"])
        area = c.opening_area(
            opening, prm[f"{prefix}_area_max"], prm[f"{prefix}_leak_area"], prm[f"{prefix}_smoothing"]
        )
        return orifice(p_a, p_b, area, prm["discharge_coefficient"])

    def linear_orifice(p_a, p_b, position_m, prefix):
        opening = c.position_opening(position_m, 0, prm[f"{prefix}_stroke"])
        area = c.opening_area(
            opening, prm[f"{prefix}_area_max"], prm[f"{prefix}_leak_area"], prm[f"{prefix}_smoothing"]
        )
        return orifice(p_a, p_b, area, prm["discharge_coefficient"])

    rho_chamber = rho(prm["chamber_pressure"])
    p_TI = c.tank_inlet_pressure(
        volume, prm["chamber_pressure"], rho_chamber, prm["gravity"], prm["tank_area"], prm["tank_inlet_height"]
    )

    m_pump = c.pump_mass_flow(
        p_T,
        p_P,
        speed,
        prm["pump_displacement"],
        prm["pump_eta_vol"],
        prm["pump_speed_nominal"],
        prm["pump_pressure_nominal"],
        (rho(p_T) + rho(p_P)) / 2,
    )
    m_bypass = relief_valve(p_P, p_T, "bypass")
    m_prv = relief_valve(p_P, p_atm, "prv")
    m_fmu = linear_orifice(p_P, p_F, throttle * prm["fmu_position_per_throttle"], "fmu")
    m_sov = linear_orifice(p_F, p_S, prm["sov_position"], "sov")
    m_inj = orifice(p_S, p_C, prm["injector_area"], prm["injector_discharge_coefficient"])
    cv_opening = c.pressure_opening(
        p_C - p_TI, prm["cv_crack_pressure"], prm["cv_open_pressure"] - prm["cv_crack_pressure"]
    )
    cv_area = c.opening_area(cv_opening, prm["cv_area_max"], prm["cv_leak_area"], prm["cv_smoothing"])
    m_cv = orifice(p_C, p_TI, cv_area, prm["discharge_coefficient"])

    ode = ca.vertcat(m_cv / rho_chamber)
    alg = (
        ca.vertcat(
            m_pump - m_bypass - m_prv - m_fmu,  # node P
            m_fmu - m_sov,  # node F
            m_sov - m_inj,  # node S
            m_inj - m_cv,  # node C
        )
        / MASS_FLOW_SCALE_KG_S
    )

    signals = ca.vertcat(
        ca.fabs(p_P - p_T),
        p_F - p_T,
        p_S - p_T,
        p_C - p_T,
        m_prv / rho(p_atm),
        m_bypass / rho(p_T),
        m_pump / rho(p_P),
        m_fmu / rho(p_P),
        m_fmu / rho(p_F),
        m_inj / rho(p_S),
        m_inj / rho(p_C),
        speed,
        throttle * prm["fmu_position_per_throttle"],
    )
    args = [x, z, u, p]
    arg_names = ["x", "z", "u", "p"]
    return Circuit(
        x=x,
        z=z,
        u=u,
        p=p,
        ode=ode,
        alg=alg,
        dae=ca.Function("dae", args, [ode, alg], arg_names, ["ode", "alg"]),
        signals=ca.Function("signals", args, [signals], arg_names, ["y"]),
        mass_flows=ca.Function(
            "mass_flows", args, [ca.vertcat(m_pump, m_bypass, m_prv, m_fmu, m_sov, m_inj, m_cv)], arg_names, ["m"]
        ),
        densities=ca.Function(
            "densities", args, [ca.vertcat(*(rho(q) for q in (p_T, p_atm, p_P, p_F, p_S, p_C)))], arg_names, ["rho"]
        ),
        initial_state=ca.Function(
            "initial_state", [p], [ca.vertcat(prm["tank_level_initial"] * prm["tank_area"])], ["p"], ["x0"]
        ),
        parameter_names=names,
    )
