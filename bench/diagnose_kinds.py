"""The benchmark of `fuelsim diagnose`: how well it names what a run holds, and what it costs. Run by hand.

    .venv/bin/python bench/diagnose_kinds.py [--healthy 50] [--catalogue 10] [--kinds 20] [--sensor 10]
        [--intermittent 10] [--pairs 10] [--physics 12] [--seeds 4] [--jobs 2] [--seed 0]

Every run carries the default sensor noise and independent motor noise on the reference inputs.
Groups (each count split over `--seeds` seeds):

- healthy: no fault (the false-alarm rate of `--kinds`);
- catalogue: a random paper fault, diagnosed with and without `--kinds`;
- kinds: a random circuit kind, abrupt or incipient (duration 2-15 s);
- sensor: a random sensor kind (bias, gain, drift, stuck, dropout) on a random circuit signal;
- intermittent: a random circuit or sensor kind, intermittent (period 0.5-5 s, duty 0.2-0.8);
- pairs: two different circuit kinds, abrupt, at their own onsets;
- physics: a physics part's kind in a run logged with its part on (docs/model.md#optional-physics):
  the drive's motor kinds (winding resistance, demagnetisation, bearing friction), or with the
  cavitation part the low boost and the inlet strainer's clogging (at 60-90 % of their range, where
  the pump starves: below it a low boost is the boost pressure kind's other sign), abrupt or
  incipient; one run in six a healthy drive run.

Onsets in [3, 25] s, magnitudes 15-60 % of the way (in the fit's coordinate) from no fault to the far
end of the kind's range (a sensor bias 1-5 % of the signal's range, a drift that reaches it over the
run, a gain 0.85-0.97 or 1.03-1.15). Prints each run, then per class precision and recall, the
healthy false-alarm rate, onset errors (median, 90th percentile) and each diagnosis's time as a
ratio to one plain run timed right before it in the same process (wall and CPU time: on shared cores
the CPU ratio is the fair one).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import time

import numpy as np

from fuelsim.faults.catalogue import FAULTS, HEALTHY
from fuelsim.faults.kinds import FaultSpec
from fuelsim.faults.profiles import Profile
from fuelsim.inference.diagnose import diagnose
from fuelsim.inference.hypotheses import BY_KEY, CIRCUIT_KINDS, SENSOR_SIGNALS
from fuelsim.inference.measurements import from_signals
from fuelsim.inference.screen import toward_far_end
from fuelsim.model.circuit import REFERENCE, Physics
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.sensors import default_sensor_model
from fuelsim.pipeline.runs import plan_run, simulate_run
from fuelsim.solver.backends import DEFAULT_OPTIONS, get_solver, physics_model

GROUPS = ("healthy", "catalogue", "kinds", "sensor", "intermittent", "pairs", "physics")
PHYSICS_KINDS = ("motor.winding_resistance", "motor.demagnetisation", "motor.bearing_friction",
                 "reservoir.low_boost_pressure", "inlet_filter.clogging")  # fmt: skip
SENSOR_KINDS = ("sensor.bias", "sensor.gain", "sensor.drift", "sensor.stuck", "sensor.dropout")
_SCALES: dict[str, float] = {}


def _onset(rng) -> float:
    return round(rng.uniform(3.0, 25.0) / 0.005) * 0.005


def _sensor_spec(rng, key: str, profile: Profile) -> FaultSpec:
    signal = SENSOR_SIGNALS[rng.integers(len(SENSOR_SIGNALS))]
    scale = _SCALES[signal]
    sign = rng.choice([-1.0, 1.0])
    magnitude = {
        "sensor.bias": sign * rng.uniform(0.01, 0.05) * scale,
        "sensor.drift": sign * rng.uniform(0.01, 0.05) * scale / 30.0,
        "sensor.gain": 1.0 + sign * rng.uniform(0.03, 0.15),
    }.get(key)
    return FaultSpec(BY_KEY[key], magnitude, profile, signal)


def _circuit_spec(rng, kind, profile: Profile) -> FaultSpec:
    return FaultSpec(kind, toward_far_end(kind, rng.uniform(0.15, 0.6)), profile)


def _physics_draw(rng) -> tuple[tuple[str, ...], tuple[FaultSpec, ...]]:
    """(the parts on, the run's faults) of one run of the physics group."""
    if rng.random() < 1 / 6:
        return ("drive",), ()
    kind = BY_KEY[PHYSICS_KINDS[rng.integers(len(PHYSICS_KINDS))]]
    onset = _onset(rng)
    profile = (
        Profile("abrupt", onset)
        if rng.random() < 0.5
        else Profile("incipient", onset, duration_s=round(rng.uniform(2, 15), 2))
    )
    fraction = rng.uniform(0.6, 0.9) if kind.part == "cavitation" else rng.uniform(0.15, 0.6)
    return (kind.part,), (FaultSpec(kind, toward_far_end(kind, fraction), profile),)


def draw(group: str, rng) -> tuple[str | None, tuple[FaultSpec, ...]]:
    """(catalogue fault or None, the run's further faults) of one run of `group`."""
    if group in ("healthy", "physics"):
        return None, ()
    if group == "catalogue":
        return FAULTS[1 + rng.integers(len(FAULTS) - 1)].name, ()
    if group == "kinds":
        kind = CIRCUIT_KINDS[rng.integers(len(CIRCUIT_KINDS))]
        onset = _onset(rng)
        profile = (
            Profile("abrupt", onset)
            if rng.random() < 0.5
            else Profile("incipient", onset, duration_s=round(rng.uniform(2, 15), 2))
        )
        return None, (_circuit_spec(rng, kind, profile),)
    if group == "sensor":
        return None, (_sensor_spec(rng, SENSOR_KINDS[rng.integers(len(SENSOR_KINDS))], Profile("abrupt", _onset(rng))),)
    if group == "intermittent":
        period = round(rng.uniform(0.5, 5.0), 2)
        profile = Profile("intermittent", _onset(rng), period_s=period, duty=round(rng.uniform(0.2, 0.8), 2))
        if rng.random() < 0.5:
            return None, (_circuit_spec(rng, CIRCUIT_KINDS[rng.integers(len(CIRCUIT_KINDS))], profile),)
        return None, (_sensor_spec(rng, SENSOR_KINDS[rng.integers(3)], profile),)
    first, second = rng.choice(len(CIRCUIT_KINDS), size=2, replace=False)
    return None, tuple(_circuit_spec(rng, CIRCUIT_KINDS[k], Profile("abrupt", _onset(rng))) for k in (first, second))


def _label(spec: FaultSpec) -> str:
    return spec.kind.key + (f"@{spec.signal}" if spec.signal else "")


def one(group: str, index: int, seed: int) -> dict:
    rng = np.random.default_rng([seed, index, GROUPS.index(group)])
    parts, specs = _physics_draw(rng) if group == "physics" else ((), ())
    model = physics_model(parts)
    solver = get_solver(DEFAULT_OPTIONS, model)
    sensors = default_sensor_model(model.signal_names)
    if not _SCALES:
        plan = plan_run(0, 0, HEALTHY, 0, {}, NoiseMode.independent, None)
        signals = simulate_run(plan, get_solver(DEFAULT_OPTIONS))
        _SCALES.update({n: float(np.abs(signals[:, REFERENCE.index("output", n)]).max()) for n in SENSOR_SIGNALS})
    catalogue, more = draw(group, rng)
    specs = specs + more
    fault = HEALTHY if catalogue is None else next(f for f in FAULTS if f.name == catalogue)
    plan = plan_run(index, seed, fault, 0, {}, NoiseMode.independent, sensors, extra=specs, physics=Physics.of(parts))
    signals = simulate_run(plan, solver)
    command = plan.speed_command_rad_s() if parts else None
    measurement = from_signals(signals, sensors, "run", index, dict(plan.parameters), command, parts)
    row = {"group": group, "seed": seed, "run": index}
    row["truth"] = catalogue or (" + ".join(sorted(_label(s) for s in specs)) if specs else "healthy")
    row["onsets"] = {_label(s): s.profile.onset_s for s in specs}
    variants = [("catalogue", False), ("kinds", True)] if group in ("catalogue", "healthy") else [("kinds", True)]
    for name, kinds in variants:
        started, cpu = time.perf_counter(), time.process_time()
        simulate_run(plan, solver)
        plain, plain_cpu = time.perf_counter() - started, time.process_time() - cpu
        started, cpu = time.perf_counter(), time.process_time()
        diagnosis = diagnose(measurement, solver, kinds=kinds)
        row[f"{name}_ratio"] = (time.perf_counter() - started) / plain
        row[f"{name}_cpu_ratio"] = (time.process_time() - cpu) / max(plain_cpu, 1e-9)  # busy cores: CPU against CPU
        best = diagnosis.ranking[0]
        labels = [f["fault"] for f in best.faults] or [best.fault]
        row[f"{name}_best"] = " + ".join(sorted(labels))
        row[f"{name}_p"] = best.probability
        row[f"{name}_onsets"] = {f["fault"]: f.get("onset_s") for f in best.faults}
        row[f"{name}_flags"] = len(best.at_bound) + len(best.unidentified)
    return row


def _scores(rows: list[dict], key: str) -> None:
    """Per class precision and recall of `key`_best against the truth."""
    classes = sorted({r["truth"] for r in rows} | {r[f"{key}_best"] for r in rows})
    print(f"{'class':44s} {'n':>4s} {'precision':>9s} {'recall':>7s}")
    for c in classes:
        said = [r for r in rows if r[f"{key}_best"] == c]
        true = [r for r in rows if r["truth"] == c]
        precision = np.mean([r["truth"] == c for r in said]) if said else float("nan")
        recall = np.mean([r[f"{key}_best"] == c for r in true]) if true else float("nan")
        print(f"{c:44s} {len(true):4d} {precision:9.3f} {recall:7.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    counts = {"healthy": 50, "catalogue": 10, "kinds": 20, "sensor": 10, "intermittent": 10, "pairs": 10, "physics": 12}
    for group, n in counts.items():
        parser.add_argument(f"--{group}", type=int, default=n)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    solver = get_solver(DEFAULT_OPTIONS)
    from fuelsim.inference.survey import prepare

    prepare(solver, True)  # compiled once, before the workers load it
    if args.physics:
        for parts in (("drive",), ("cavitation",)):
            prepare(get_solver(DEFAULT_OPTIONS, physics_model(parts)), True, parts)
    tasks = []
    for group in GROUPS:
        n = getattr(args, group)
        tasks += [(group, i, args.seed + i % args.seeds) for i in range(n)]
    rows = []
    with cf.ProcessPoolExecutor(args.jobs) as pool:
        for row in pool.map(one, *zip(*tasks, strict=True)) if tasks else ():
            rows.append(row)
            line = f"{row['group']:12s} s{row['seed']} r{row['run']:3d} {row['truth'][:44]:44s}"
            line += f" -> {row['kinds_best'][:44]:44s}"
            print(line + f" p={row['kinds_p']:.3f} {row['kinds_ratio']:.0f}x", flush=True)
    for group in GROUPS:
        mine = [r for r in rows if r["group"] == group]
        if not mine:
            continue
        right = [r["kinds_best"] == r["truth"] for r in mine]
        print(
            f"\n== {group}: {len(mine)} runs, named right with --kinds {sum(right)}/{len(mine)} ({np.mean(right):.3f})"
        )
        if group == "healthy":
            print(f"false alarms with --kinds: {len(mine) - sum(right)}/{len(mine)}")
        if group == "catalogue":
            print(f"catalogue alone: {sum(r['catalogue_best'] == r['truth'] for r in mine)}/{len(mine)}")
        if group == "pairs":
            both = [set(r["truth"].split(" + ")) <= set(r["kinds_best"].split(" + ")) for r in mine]
            print(f"both faults named: {sum(both)}/{len(mine)}")
        errors = [abs(r["kinds_onsets"][k] - t) for r in mine for k, t in r["onsets"].items()
                  if r["kinds_onsets"].get(k) is not None]  # fmt: skip
        if errors:
            print(f"onset error where named: median {np.median(errors):.3f} s, p90 {np.percentile(errors, 90):.3f} s")
        flagged = sum(r["kinds_flags"] > 0 for r in mine)
        print(f"best hypothesis with a value at a bound or unidentified: {flagged}/{len(mine)}")
    print("\n== per class (--kinds)")
    _scores(rows, "kinds")
    kinds_ratio = [r["kinds_ratio"] for r in rows]
    kinds_cpu = [r["kinds_cpu_ratio"] for r in rows]
    print(
        f"\ncost of a --kinds diagnosis: median {np.median(kinds_ratio):.0f}x a plain run in wall time, "
        f"{np.median(kinds_cpu):.0f}x in CPU time (target <= 100x)"
    )
    for group in GROUPS:
        mine = [r for r in rows if r["group"] == group]
        if mine:
            wall, cpu = [r["kinds_ratio"] for r in mine], [r["kinds_cpu_ratio"] for r in mine]
            print(
                f"  {group:12s} median {np.median(wall):.0f}x, max {np.max(wall):.0f}x "
                f"(CPU median {np.median(cpu):.0f}x, max {np.max(cpu):.0f}x)"
            )
    catalogue = [r for r in rows if "catalogue_ratio" in r]
    if catalogue:
        wall, cpu = [r["catalogue_ratio"] for r in catalogue], [r["catalogue_cpu_ratio"] for r in catalogue]
        print(
            f"cost of a catalogue diagnosis: median {np.median(wall):.0f}x a plain run in wall time, "
            f"{np.median(cpu):.0f}x in CPU time (target <= 30x)"
        )


if __name__ == "__main__":
    main()
