"""A named declaration of a semi-explicit DAE: x' = f(x, z, u, p), 0 = g(x, z, u, p) (docs/model.md#dae).

A `ModelBuilder` collects every state, algebraic unknown, input, equation and output by name, with
its unit, description and expression, together with the circuit's topology (nodes, branches, the
health variable each branch belongs to, and what each output sensor measures). `build()` checks the
declaration (unique names, as many equations as unknowns, an ODE and an initial value for every
state, outputs that depend on nothing undeclared) and freezes it into a `Model` whose CasADi functions
have fixed signatures. Sizes, orders and index lookups are read from the `Model`; nothing else
restates them. In the spirit of do-mpc's `set_variable` and CasADi's `DaeBuilder`.

Units: a variable can be stored scaled (`scale`): its SI value is `scale` times the stored value, and
the builder hands out the SI expression, so component laws never see the scaling.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import casadi as ca

from fuelsim.errors import FuelsimError

ROLES = ("state", "algebraic", "input", "equation", "output")


class DeclarationError(FuelsimError, ValueError):
    """A model declaration that cannot be frozen (duplicate name, counts that do not match, ...)."""


@dataclass(frozen=True)
class Declared:
    """One named entry of the model: a variable, an equation or an output.

    `unit` is the unit of the stored value; `scale` converts it to SI (SI value = scale x stored).
    """

    name: str
    unit: str
    description: str
    scale: float = 1.0
    section: str = ""


@dataclass(frozen=True)
class Node:
    """A point of the circuit with one pressure: a boundary (fixed or given) or an internal unknown."""

    name: str
    kind: str  # "boundary" or "internal"
    description: str
    health: str | None = None
    pressure_parameter: str | None = None  # a boundary held at this parameter's pressure [Pa, absolute]


@dataclass(frozen=True)
class Branch:
    """A two-port element from `port_a` to `port_b` (positive mass flow A -> B) and its health variable."""

    name: str
    port_a: str
    port_b: str
    health: str | None  # None: not one of the paper's health variables
    description: str
    section: str


@dataclass(frozen=True)
class Sensor:
    """What a logged output measures.

    kind "pressure": p(node) - p(reference), or its absolute value when `rectified`; kind "flow":
    the branch's mass flow divided by the density at `node`; kind "input": a multiple of the input
    `source`.
    """

    kind: str
    node: str | None = None
    reference: str | None = None
    branch: str | None = None
    source: str | None = None
    rectified: bool = False
    health: str = "sensor"


@dataclass(frozen=True, eq=False)
class Model:
    """A frozen DAE with named parts. Built by `ModelBuilder.build()`; never changed afterwards.
    Compared and hashed by identity (`build_circuit` hands out one object per declaration).

    Functions (SX; inputs x, z, u, p unless noted):
      dae            -> (ode, alg)     the semi-explicit DAE, each entry in its declared unit
      signals        -> y              the logged outputs, before any sensor fault
      quantities[k]  -> one vector     named groups of monitored expressions (e.g. branch mass flows)
      initial_state(p) -> x0
    """

    name: str
    parameter_names: tuple[str, ...]
    declared: Mapping[str, tuple[Declared, ...]]
    nodes: tuple[Node, ...]
    branches: tuple[Branch, ...]
    sensors: Mapping[str, Sensor]
    health_names: tuple[str, ...]
    quantity_names: Mapping[str, tuple[str, ...]]
    x: ca.SX
    z: ca.SX
    u: ca.SX
    p: ca.SX
    ode: ca.SX
    alg: ca.SX
    dae: ca.Function
    signals: ca.Function
    quantities: Mapping[str, ca.Function]
    initial_state: ca.Function
    fast_states: tuple[str, ...] = ()  # states that move within one grid step (`ModelBuilder.state`)

    def names(self, role: str) -> tuple[str, ...]:
        """Names of the entries of `role` (state, algebraic, input, equation, output), in vector order."""
        return tuple(d.name for d in self.declared[role])

    def units(self, role: str) -> tuple[str, ...]:
        return tuple(d.unit for d in self.declared[role])

    def index(self, role: str, name: str) -> int:
        """Position of `name` in the vector of `role`; KeyError naming the known entries."""
        names = self.names(role)
        if name not in names:
            raise KeyError(f"{self.name} has no {role} {name!r}; known: {', '.join(names)}")
        return names.index(name)

    @property
    def signal_names(self) -> tuple[str, ...]:
        return self.names("output")

    @property
    def signal_units(self) -> tuple[str, ...]:
        return self.units("output")

    @property
    def input_signals(self) -> tuple[str, ...]:
        """The logged signals that measure an input (sensor kind "input"), in the signals' order:
        an identification rebuilds them into the inputs instead of fitting them."""
        return tuple(n for n in self.signal_names if self.sensors[n].kind == "input")

    @property
    def sizes(self) -> dict[str, int]:
        return {"x": self.x.numel(), "z": self.z.numel(), "u": self.u.numel(), "p": self.p.numel()}

    @property
    def mass_flows(self) -> ca.Function:
        """Branch mass flows [kg/s], in `branches` order."""
        return self.quantities["mass_flows"]

    @property
    def densities(self) -> ca.Function:
        """Mixture density [kg/m^3] at each node that has a pressure of its own, in `quantity_names` order."""
        return self.quantities["densities"]


@dataclass
class _Entry:
    declared: Declared
    symbol: ca.SX | None = None
    expression: ca.SX | None = None


class ModelBuilder:
    """Collects a model's declaration; `build()` freezes it.

    `prm` is a read-only mapping from parameter names to the symbols of the parameter vector p, in
    the order the builder was given them.
    """

    def __init__(self, name: str, parameter_names: Sequence[str]):
        self.name = name
        self._parameter_names = tuple(parameter_names)
        if len(set(self._parameter_names)) != len(self._parameter_names):
            raise DeclarationError(f"{name}: repeated parameter names")
        self._p = ca.SX.sym("p", len(self._parameter_names))
        self.prm: Mapping[str, ca.SX] = MappingProxyType({n: self._p[i] for i, n in enumerate(self._parameter_names)})
        self._entries: dict[str, dict[str, _Entry]] = {role: {} for role in ROLES}
        self._odes: dict[str, ca.SX] = {}
        self._initial: dict[str, ca.SX] = {}
        self._nodes: dict[str, Node] = {}
        self._branches: dict[str, Branch] = {}
        self._sensors: dict[str, Sensor] = {}
        self._health: tuple[str, ...] = ()
        self._quantities: dict[str, dict[str, ca.SX]] = {}
        self._symbols: dict[str, list[ca.SX]] = {"state": [], "algebraic": [], "input": []}
        self._fast: list[str] = []

    # -- variables ------------------------------------------------------------------------------

    def _declare(self, role: str, declared: Declared) -> _Entry:
        if any(declared.name in entries for entries in self._entries.values()):
            raise DeclarationError(f"{self.name}: {declared.name!r} is declared twice")
        entry = _Entry(declared)
        self._entries[role][declared.name] = entry
        return entry

    def _variable(self, role: str, name, unit, description, scale, section) -> ca.SX:
        entry = self._declare(role, Declared(name, unit, description, scale, section))
        entry.symbol = ca.SX.sym(name)
        self._symbols[role].append(entry.symbol)
        return entry.symbol * scale if scale != 1.0 else entry.symbol

    def state(
        self, name: str, unit: str, description: str, section: str = "", scale: float = 1.0, fast: bool = False
    ) -> ca.SX:
        """Declare a differential state; returns its SI expression. `fast`: it moves noticeably within
        one 5 ms step (a time constant of seconds, not days), so the trapezoid predicts its motion
        (docs/model.md#numerical-method)."""
        if fast:
            self._fast.append(name)
        return self._variable("state", name, unit, description, scale, section)

    def algebraic(self, name: str, unit: str, description: str, section: str = "", scale: float = 1.0) -> ca.SX:
        """Declare an algebraic unknown; returns its SI expression (scale x the stored unknown)."""
        return self._variable("algebraic", name, unit, description, scale, section)

    def input(self, name: str, unit: str, description: str, section: str = "") -> ca.SX:
        """Declare an input signal u; returns its symbol."""
        return self._variable("input", name, unit, description, 1.0, section)

    # -- equations and outputs ------------------------------------------------------------------

    def ode(self, state: str, rhs: ca.SX, initial: ca.SX) -> None:
        """d(state)/dt = rhs (in the state's stored unit per second), with its initial value (a function of p)."""
        if state not in self._entries["state"]:
            raise DeclarationError(f"{self.name}: ODE for undeclared state {state!r}")
        if state in self._odes:
            raise DeclarationError(f"{self.name}: two ODEs for state {state!r}")
        self._odes[state] = rhs
        self._initial[state] = initial

    def equation(
        self, name: str, residual: ca.SX, unit: str, description: str, section: str = "", scale: float = 1.0
    ) -> None:
        """Declare 0 = residual (in SI); stored divided by `scale`, so its unit is `unit`."""
        entry = self._declare("equation", Declared(name, unit, description, scale, section))
        entry.expression = residual / scale if scale != 1.0 else residual

    def output(
        self, name: str, unit: str, expression: ca.SX, description: str, sensor: Sensor, section: str = ""
    ) -> None:
        """Declare a logged output signal and what it measures (its nodes and branch declared before it)."""
        for node in (sensor.node, sensor.reference):
            if node is not None and node not in self._nodes:
                raise DeclarationError(f"{self.name}: output {name!r} measures undeclared node {node!r}")
        if sensor.branch is not None and sensor.branch not in self._branches:
            raise DeclarationError(f"{self.name}: output {name!r} measures undeclared branch {sensor.branch!r}")
        self._check_health(f"output {name!r}", sensor.health)
        entry = self._declare("output", Declared(name, unit, description, 1.0, section))
        entry.expression = expression
        self._sensors[name] = sensor

    def quantity(self, group: str, name: str, expression: ca.SX) -> None:
        """A named monitored expression in `group` (e.g. the mass flow of a branch); not an output."""
        entries = self._quantities.setdefault(group, {})
        if name in entries:
            raise DeclarationError(f"{self.name}: quantity {group}/{name} declared twice")
        entries[name] = expression

    def expression(self, group: str, name: str) -> ca.SX:
        """A quantity declared earlier (e.g. `expression("pressures", "TI")`), for extensions to build on."""
        try:
            return self._quantities[group][name]
        except KeyError:
            known = ", ".join(f"{g}/{n}" for g, entries in self._quantities.items() for n in entries)
            raise DeclarationError(f"{self.name}: no quantity {group}/{name}; known: {known}") from None

    def variable(self, name: str) -> ca.SX:
        """The SI expression of a declared state, algebraic unknown or input."""
        for role in ("state", "algebraic", "input"):
            if name in self._entries[role]:
                entry = self._entries[role][name]
                return entry.symbol * entry.declared.scale if entry.declared.scale != 1.0 else entry.symbol
        raise DeclarationError(f"{self.name}: no variable {name!r}")

    # -- topology -------------------------------------------------------------------------------

    def health_variables(self, names: Sequence[str]) -> None:
        """The components of the health vector h0, h1, ... in order (True = nominal)."""
        if len(set(names)) != len(names):
            raise DeclarationError(f"{self.name}: repeated health variable")
        self._health = tuple(names)

    def node(
        self,
        name: str,
        kind: str,
        description: str,
        health: str | None = None,
        pressure_parameter: str | None = None,
    ) -> None:
        """A node; a boundary held at a fixed pressure names the parameter that sets it."""
        if pressure_parameter is not None and pressure_parameter not in self.prm:
            raise DeclarationError(f"{self.name}: node {name!r} pressure parameter {pressure_parameter!r} unknown")
        if kind not in ("boundary", "internal"):
            raise DeclarationError(f"{self.name}: node {name!r} kind {kind!r} is not boundary or internal")
        if name in self._nodes:
            raise DeclarationError(f"{self.name}: node {name!r} declared twice")
        self._check_health(f"node {name!r}", health)
        self._nodes[name] = Node(name, kind, description, health, pressure_parameter)

    def _check_health(self, what: str, health: str | None) -> None:
        if health is not None and health not in self._health:
            raise DeclarationError(f"{self.name}: {what} has unknown health variable {health!r}")

    def branch(
        self,
        name: str,
        port_a: str,
        port_b: str,
        health: str | None,
        mass_flow: ca.SX,
        description: str,
        section: str,
    ) -> None:
        """A two-port element A -> B with its mass flow [kg/s] (also the quantity mass_flows/name)."""
        for port in (port_a, port_b):
            if port not in self._nodes:
                raise DeclarationError(f"{self.name}: branch {name!r} connects undeclared node {port!r}")
        self._check_health(f"branch {name!r}", health)
        if name in self._branches:
            raise DeclarationError(f"{self.name}: branch {name!r} declared twice")
        self._branches[name] = Branch(name, port_a, port_b, health, description, section)
        self.quantity("mass_flows", name, mass_flow)

    # -- freeze ---------------------------------------------------------------------------------

    def _check(self) -> None:
        e = self._entries
        states, unknowns, equations = list(e["state"]), list(e["algebraic"]), list(e["equation"])
        missing = [s for s in states if s not in self._odes]
        if missing:
            raise DeclarationError(f"{self.name}: no ODE for state(s) {', '.join(missing)}")
        if len(equations) != len(unknowns):
            raise DeclarationError(
                f"{self.name}: {len(equations)} algebraic equations for {len(unknowns)} unknowns "
                f"({', '.join(equations)} / {', '.join(unknowns)})"
            )

    def build(self) -> Model:
        """Check the declaration and freeze it into a `Model` (DeclarationError if it is inconsistent)."""
        self._check()
        x, z, u = (ca.vertcat(*self._symbols[r]) for r in ("state", "algebraic", "input"))
        x, z, u = (v if v.numel() else ca.SX(0, 1) for v in (x, z, u))
        p = self._p
        states = list(self._entries["state"])
        ode = ca.vertcat(*(self._odes[s] for s in states))
        alg = ca.vertcat(*(entry.expression for entry in self._entries["equation"].values()))
        y = ca.vertcat(*(entry.expression for entry in self._entries["output"].values()))
        args, arg_names = [x, z, u, p], ["x", "z", "u", "p"]

        def function(name: str, outputs: list, output_names: list) -> ca.Function:
            try:
                return ca.Function(name, args, outputs, arg_names, output_names)
            except RuntimeError as exc:  # a free symbol: an expression uses something undeclared
                raise DeclarationError(f"{self.name}: {name} uses an undeclared symbol ({exc})") from None

        quantities = {
            group: function(group, [ca.vertcat(*entries.values())], [group])
            for group, entries in self._quantities.items()
        }
        initial = ca.vertcat(*(self._initial[s] for s in states))
        try:
            initial_state = ca.Function("initial_state", [p], [initial], ["p"], ["x0"])
        except RuntimeError as exc:
            raise DeclarationError(f"{self.name}: an initial value depends on more than p ({exc})") from None
        return Model(
            name=self.name,
            parameter_names=self._parameter_names,
            declared=MappingProxyType(
                {role: tuple(entry.declared for entry in self._entries[role].values()) for role in ROLES}
            ),
            nodes=tuple(self._nodes.values()),
            branches=tuple(self._branches.values()),
            sensors=MappingProxyType(dict(self._sensors)),
            health_names=self._health,
            quantity_names=MappingProxyType({g: tuple(entries) for g, entries in self._quantities.items()}),
            x=x,
            z=z,
            u=u,
            p=p,
            ode=ode,
            alg=alg,
            dae=function("dae", [ode, alg], ["ode", "alg"]),
            signals=function("signals", [y], ["y"]),
            quantities=MappingProxyType(quantities),
            initial_state=initial_state,
            fast_states=tuple(self._fast),
        )


Extension = Callable[[ModelBuilder], None]
"""A function that adds declarations to a builder: a sensor, a branch, a second injector line."""

__all__ = ["Branch", "Declared", "DeclarationError", "Extension", "Model", "ModelBuilder", "Node", "Sensor"]
