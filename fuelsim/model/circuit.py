"""The fuel circuit assembled from its components into one semi-explicit DAE (docs/model.md section 6).

    x' = f(x, z, u, p),   0 = g(x, z, u, p)

x = tank liquid volume [m^3]; z = the pressure drops across the pump and the three series orifices in
bar, (p_P - p_T, p_P - p_F, p_F - p_S, p_S - p_C), and the mass flow of that series chain in g/s;
u = (motor speed [rad/s], throttle [1]); p = every model parameter of the registry, in registry
order. g = mass balances at node P and the check valve [g/s] and, for each series orifice, its drop
against the inverse orifice law [bar]: the same network as the node balances of docs/model.md 6.2,
written so that Newton converges when the chain carries almost no flow. `build_circuit()` returns a
frozen `Circuit` whose CasADi functions have fixed signatures; fault modes and per-run draws are
values of p, never another model.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca

from fuelsim.model import components as c
from fuelsim.model.fluid import mixture_density
from fuelsim.model.parameters import MODEL_PARAMETERS

PRESSURE_SCALE_PA = 1e5  # z holds pressure differences in bar
MASS_FLOW_SCALE_KG_S = 1e-3  # mass flows and mass balances in g/s

STATE_NAMES = ("tank_volume",)
STATE_UNITS = ("m^3",)
ALGEBRAIC_NAMES = ("dp_pump", "dp_fmu", "dp_sov", "dp_injector", "chain_mass_flow")
ALGEBRAIC_UNITS = ("bar",) * 4 + ("g/s",)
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
    z = ca.SX.sym("z", 5)
    u = ca.SX.sym("u", 2)

    volume = x[0]
    speed, throttle = u[0], u[1]
    p_T = prm["boost_pressure"]
    # Drops across the pump and the series orifices, straight from z (no cancellation of absolutes),
    # and the mass flow of the series chain FMU -> shut-off -> injector -> check valve.
    dp_pump, dp_fmu, dp_sov, dp_inj = (z[i] * PRESSURE_SCALE_PA for i in range(4))
    m_chain = z[4] * MASS_FLOW_SCALE_KG_S
    p_P = p_T + dp_pump
    p_F = p_P - dp_fmu
    p_S = p_F - dp_sov
    p_C = p_S - dp_inj
    p_atm = prm["atmospheric_pressure"]

    def rho(pressure):
        return mixture_density(pressure, prm)

    def orifice_args(p_a, p_b, area, cd):
        return area, cd, (rho(p_a) + rho(p_b)) / 2, prm["kinematic_viscosity"], prm["critical_reynolds"]

    def area_of(opening, prefix):
        return c.opening_area(
            opening, prm[f"{prefix}_area_max"], prm[f"{prefix}_leak_area"], prm[f"{prefix}_smoothing"]
        )

    def relief_valve(p_a, p_b, dp, prefix):
        opening = c.pressure_opening(dp, prm[f"{prefix}_set_pressure"], prm[f"{prefix}_pressure_range"])
        return c.orifice_mass_flow(dp, *orifice_args(p_a, p_b, area_of(opening, prefix), prm["discharge_coefficient"]))

    def linear_orifice_args(p_a, p_b, position_m, prefix):
        opening = c.position_opening(position_m, 0, prm[f"{prefix}_stroke"])
        return orifice_args(p_a, p_b, area_of(opening, prefix), prm["discharge_coefficient"])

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
    m_bypass = relief_valve(p_P, p_T, dp_pump, "bypass")
    m_prv = relief_valve(p_P, p_atm, (p_T - p_atm) + dp_pump, "prv")
    fmu = linear_orifice_args(p_P, p_F, throttle * prm["fmu_position_per_throttle"], "fmu")
    sov = linear_orifice_args(p_F, p_S, prm["sov_position"], "sov")
    inj = orifice_args(p_S, p_C, prm["injector_area"], prm["injector_discharge_coefficient"])
    dp_cv = (p_T - p_TI) + dp_pump - dp_fmu - dp_sov - dp_inj
    cv_opening = c.pressure_opening(dp_cv, prm["cv_crack_pressure"], prm["cv_open_pressure"] - prm["cv_crack_pressure"])
    m_cv = c.orifice_mass_flow(dp_cv, *orifice_args(p_C, p_TI, area_of(cv_opening, "cv"), prm["discharge_coefficient"]))
    # What each branch passes at these pressures (the forward law; equal to m_chain on the solution).
    m_fmu, m_sov, m_inj = (c.orifice_mass_flow(dp, *a) for dp, a in ((dp_fmu, fmu), (dp_sov, sov), (dp_inj, inj)))

    ode = ca.vertcat(m_cv / rho_chamber)
    # Node P and the check valve balance mass [g/s]; each series orifice passes the chain flow, written
    # as its drop [bar] through the inverse law (section 6.2).
    alg = ca.vertcat(
        (m_pump - m_bypass - m_prv - m_chain) / MASS_FLOW_SCALE_KG_S,
        (dp_fmu - c.orifice_pressure_drop(m_chain, *fmu)) / PRESSURE_SCALE_PA,
        (dp_sov - c.orifice_pressure_drop(m_chain, *sov)) / PRESSURE_SCALE_PA,
        (dp_inj - c.orifice_pressure_drop(m_chain, *inj)) / PRESSURE_SCALE_PA,
        (m_cv - m_chain) / MASS_FLOW_SCALE_KG_S,
    )

    signals = ca.vertcat(
        ca.fabs(dp_pump),
        dp_pump - dp_fmu,
        dp_pump - dp_fmu - dp_sov,
        dp_pump - dp_fmu - dp_sov - dp_inj,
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
