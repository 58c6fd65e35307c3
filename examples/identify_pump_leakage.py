"""Identify the volumetric efficiency of a leaky pump from a noisy run, and plot the fit.

    .venv/bin/python examples/identify_pump_leakage.py [--out fit.png] [--seed 3]

A pump-leakage run is simulated with the default sensor model (test-bench accuracies), then
pump_eta_vol, injector_area and chamber_pressure are fitted to its logged signals with the inputs
rebuilt from the log, as `fuelsim identify` does. Prints the estimates with their standard errors
next to the truth, and plots measured and fitted pump flow and pump pressure.
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fuelsim.faults.catalogue import get_fault  # noqa: E402
from fuelsim.inference.identify import WeightedRun, identify  # noqa: E402
from fuelsim.inference.measurements import from_signals  # noqa: E402
from fuelsim.model.inputs import NoiseMode  # noqa: E402
from fuelsim.model.sensors import default_sensor_model  # noqa: E402
from fuelsim.pipeline.runs import plan_run, simulate_run  # noqa: E402
from fuelsim.solver.backends import get_solver  # noqa: E402
from fuelsim.solver.base import options_for  # noqa: E402

NAMES = ["pump_eta_vol", "injector_area", "chamber_pressure"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="identify_pump_leakage.png")
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()

    solver = get_solver(options_for("trapezoid"))
    sensors = default_sensor_model(solver.model.signal_names)
    plan = plan_run(0, args.seed, get_fault("pump_leakage"), 0, {}, NoiseMode.independent, sensors)
    measurement = from_signals(simulate_run(plan, solver), sensors)
    result = identify(measurement, solver, NAMES)

    print(f"converged: {result.converged} in {result.iterations} iterations")
    for name in NAMES:
        truth, estimate, error = plan.parameters[name], result.estimates[name], result.std_errors[name]
        print(
            f"{name:18s} truth {truth:.6g}  estimate {estimate:.6g} +- {error:.2g}  "
            f"({(estimate - truth) / error:+.1f} se)"
        )

    model = WeightedRun(measurement, solver, NAMES, {})
    fitted = model.model_signals([result.estimates[n] for n in NAMES])
    t = measurement.time_s
    figure, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for axis, name, scale, unit in ((axes[0], "Flow_Pump", 1e3, "L/s"), (axes[1], "p_Pump", 1e-5, "bar")):
        j = measurement.signal_names.index(name)
        k = model.signals.index(name)
        axis.plot(t, measurement.signals[:, j] * scale, ".", markersize=1, color="0.6", label="measured (noisy)")
        axis.plot(t, fitted[:, k] * scale, color="C0", label="fitted model")
        axis.set_ylabel(f"{name} [{unit}]")
        axis.legend(loc="lower right")
    axes[1].set_xlabel("t [s]")
    eta, truth = result.estimates["pump_eta_vol"], plan.parameters["pump_eta_vol"]
    axes[0].set_title(f"pump leakage: eta_vol = {eta:.4f} (truth {truth:.4f})")
    figure.tight_layout()
    figure.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
