"""Isothermal liquid with entrained air: the mixture density law (docs/model.md#fluid-properties)."""

from __future__ import annotations

import casadi as ca


def mixture_density(pressure_pa, prm):
    """Density [kg/m^3] of liquid with non-dissolving entrained air at absolute `pressure_pa`.

    rho(p) = (rho_L0 + a rho_g0) / (exp(-(p - p0)/beta) + a (p0/p)^(1/n)),  a = alpha0/(1 - alpha0).
    The pressure is guarded from below by `min_pressure` so the air term stays finite.
    """
    p = ca.fmax(pressure_pa, prm["min_pressure"])
    p0 = prm["atmospheric_pressure"]
    a = prm["air_fraction"] / (1 - prm["air_fraction"])
    numerator = prm["liquid_density"] + a * prm["air_density"]
    liquid = ca.exp(-(p - p0) / prm["bulk_modulus"])
    # (p0/p)^(1/n) as exp(ln(p0/p)/n): its derivative reuses the exponential, where pow's needs a
    # second pow; the density is the costliest part of every Newton iteration.
    air = a * ca.exp(ca.log(p0 / p) / prm["air_polytropic_index"])
    return numerator / (liquid + air)


_LN10 = 2.302585092994046  # ln 10: the Walther law's base-10 logarithms as natural ones (no pow)
KELVIN_AT_0C = 273.15


def fuel_liquid_density(temperature_k, prm):
    """Jet A / Jet A-1 liquid density [kg/m^3], linear in temperature (docs/model.md#fuel-temperature)."""
    return prm["fuel_density_0c"] + prm["fuel_density_slope"] * (temperature_k - KELVIN_AT_0C)


def fuel_kinematic_viscosity(temperature_k, prm):
    """Kinematic viscosity [m^2/s] by the Walther equation of ASTM D341 (docs/model.md#fuel-temperature):
    log10 log10(nu_cSt + 0.7) = A - B log10(T)."""
    log_log = prm["walther_a"] - prm["walther_b"] * ca.log(temperature_k) / _LN10
    return (ca.exp(ca.exp(log_log * _LN10) * _LN10) - 0.7) * 1e-6


def fuel_vapour_pressure(temperature_k, prm):
    """Vapour pressure [Pa], Clausius-Clapeyron: ln p_v = a - b / T (docs/model.md#fuel-temperature)."""
    return ca.exp(prm["vapour_pressure_a"] - prm["vapour_pressure_b"] / temperature_k)


def fuel_bulk_modulus(temperature_k, prm):
    """Isothermal liquid bulk modulus [Pa], exponential in temperature as the Tait equation's B(T)
    (docs/model.md#fuel-temperature): beta_L = beta_0C exp(-b_K (T - 273.15))."""
    return prm["fuel_bulk_modulus_0c"] * ca.exp(-prm["fuel_bulk_modulus_slope"] * (temperature_k - KELVIN_AT_0C))


def fuel_at_temperature(temperature_k, prm) -> dict:
    """The registry's constant fluid properties the fuel-temperature part replaces, at `temperature_k`
    (docs/model.md#fuel-temperature): what every law of the circuit, and the mass balances of a
    dataset's validation, read instead."""
    return {
        "liquid_density": fuel_liquid_density(temperature_k, prm),
        "kinematic_viscosity": fuel_kinematic_viscosity(temperature_k, prm),
        "bulk_modulus": fuel_bulk_modulus(temperature_k, prm),
    }
