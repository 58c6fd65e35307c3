"""The system description: a diagnosis researcher rebuilds the circuit's residuals from the JSON alone."""

from __future__ import annotations

import ast
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from fuelsim.cli import app
from fuelsim.faults.catalogue import get_fault
from fuelsim.model.inputs import NoiseMode
from fuelsim.pipeline.runs import plan_run, run_inputs
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for

FUNCTIONS = {
    "exp": math.exp, "log": math.log, "sqrt": math.sqrt, "fabs": abs, "fmax": max, "fmin": min,
    "lt": lambda x, y: float(x < y), "le": lambda x, y: float(x <= y), "not_": lambda x: float(x == 0),
    "if_else_zero": lambda c, x: x if c != 0 else 0.0,
}  # fmt: skip
_BINARY = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
           ast.Div: lambda a, b: a / b}  # fmt: skip


def evaluate(text: str, env: dict[str, float]) -> float:
    """The description's grammar, and nothing else (never eval): numbers, names, + - * / ** 2, calls."""

    def walk(node):
        if isinstance(node, ast.Expression):
            return walk(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, float | int):
            return float(node.value)
        if isinstance(node, ast.Name):
            return env[node.id]
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return -walk(node.operand)
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            return _BINARY[type(node.op)](walk(node.left), walk(node.right))
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow) and getattr(node.right, "value", None) == 2:
            return walk(node.left) ** 2
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in FUNCTIONS:
            return FUNCTIONS[node.func.id](*(walk(a) for a in node.args))
        raise ValueError(f"not in the grammar: {ast.dump(node)[:80]}")

    # `not` is a Python keyword: the grammar's not(x) is parsed as a call of `not_`.
    return walk(ast.parse(text.replace("not(", "not_("), mode="eval"))


def run_program(program: dict, env: dict[str, float]) -> float:
    local = dict(env)
    for name, text in program["let"]:
        local[name] = evaluate(text, local)
    return evaluate(program["value"], local)


@pytest.fixture(scope="module")
def description():
    result = CliRunner().invoke(app, ["topology", "--format", "json"])
    assert result.exit_code == 0
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def sample():
    """A healthy noisy run at t = 16 s (throttle 0.9): its logged signals, state, inputs and parameters."""
    solver = get_solver(options_for("trapezoid"))
    plan = plan_run(3, 1, get_fault("healthy"), 0, {}, NoiseMode.independent)
    p = np.array(plan.parameters.model_vector())
    trajectory = solver.simulate(p, run_inputs(plan))
    k = 3200
    return trajectory, k, dict(zip(solver.model.parameter_names, p, strict=True)), solver.model


def test_the_description_round_trips_and_names_the_seven_health_variables(description):
    assert description["schema"] == "fuelsim-system" and description["version"] == 1
    assert json.loads(json.dumps(description)) == description
    names = [h["name"] for h in description["health_variables"]]
    assert names == ["motor", "sensor", "pump", "prv", "fmu", "bypass_valve", "reservoir"]
    named = {c["health"] for c in description["components"]} | {n["health"] for n in description["nodes"]}
    named |= {s["health"] for s in description["sensors"]}
    assert {"sensor", "pump", "prv", "fmu", "bypass_valve", "reservoir"} <= named
    assert {v["role"] for v in description["variables"].values()} == {"node pressure", "input", "state", "parameter"}


def test_mass_balances_rebuilt_from_the_json_alone_hold_on_a_simulated_sample(description, sample):
    trajectory, k, parameters, _ = sample
    signals = dict(zip([s["signal"] for s in description["sensors"]], trajectory.signals[k], strict=True))
    # Everything below comes from the description and a logged sample: node pressures from the
    # pressure sensors (relative to T, the boost node), the inputs from their sensors, the tank volume.
    env = {**parameters, "tank_volume": float(trajectory.state[k, 0])}
    env["motor_speed"] = signals["RPM_Motor"]
    env["throttle"] = signals["Signal_Throttle"] / parameters["fmu_position_per_throttle"]
    p_T = run_program(next(n for n in description["nodes"] if n["name"] == "T")["pressure"], env)
    for node, signal in (("P", "p_Pump"), ("F", "p_FMU"), ("S", "p_Shut"), ("C", "p_Combustion")):
        env[f"p_{node}"] = p_T + signals[signal]
    flows = {c["name"]: run_program(c["mass_flow_kg_s"], env) for c in description["components"]}
    internal = [n["name"] for n in description["nodes"] if n["kind"] == "internal"]
    for node in internal:
        inflow = sum(flows[c["name"]] for c in description["components"] if c["to"] == node)
        outflow = sum(flows[c["name"]] for c in description["components"] if c["from"] == node)
        assert abs(inflow - outflow) <= 1e-9 * flows["pump"], (node, inflow, outflow)
    assert flows["pump"] > 0.5  # kg/s at full speed: a real balance, not 0 = 0


def test_the_described_laws_are_the_models_own(description, sample):
    trajectory, k, parameters, model = sample
    x, z = trajectory.state[k], trajectory.algebraic[k]
    u = np.array([trajectory.signals[k, 11], trajectory.signals[k, 12] / parameters["fmu_position_per_throttle"]])
    p = np.array(list(parameters.values()))
    flows = np.asarray(model.quantities["mass_flows"](x, z, u, p)).ravel()
    pressures = np.asarray(model.quantities["pressures"](x, z, u, p)).ravel()
    env = {**parameters, "tank_volume": float(x[0]), "motor_speed": u[0], "throttle": u[1]}
    env.update({f"p_{n}": v for n, v in zip(model.quantity_names["pressures"], pressures, strict=True)})
    for c, expected in zip(description["components"], flows, strict=True):
        assert run_program(c["mass_flow_kg_s"], env) == pytest.approx(expected, rel=1e-12, abs=1e-15), c["name"]
    for s, expected in zip(description["sensors"], trajectory.signals[k], strict=True):
        assert run_program(s["value"], env) == pytest.approx(expected, rel=1e-12, abs=1e-15), s["signal"]


def test_dot_and_errors(tmp_path):
    runner = CliRunner()
    dot = runner.invoke(app, ["topology", "--format", "dot"])
    assert dot.exit_code == 0 and dot.stdout.startswith('digraph "fuel_circuit"')
    assert '"P" -> "F" [label="fmu (fmu)"]' in dot.stdout
    bad = runner.invoke(app, ["topology", "--format", "yaml"])
    assert bad.exit_code == 2 and "--format 'yaml' is not one of: json, dot" in bad.stderr
    target = tmp_path / "system.json"
    assert runner.invoke(app, ["topology", "--out", str(target)]).exit_code == 0
    assert json.loads(target.read_text())["schema"] == "fuelsim-system"
    again = runner.invoke(app, ["topology", "--out", str(target)])
    assert again.exit_code == 2 and "exists; pass --overwrite" in again.stderr
