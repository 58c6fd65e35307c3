"""`fuelsim monitor` scored like the benchmark, on held-out missions (random throttle and pump speed,
default sensors, seeds no test uses).

    .venv/bin/python bench/online.py [--runs-per-kind 5] [--healthy-minutes 30] [--duration 60] [--jobs 1]

Every circuit fault kind (`fuelsim faults --kinds`, those that change a model parameter) streams
abrupt at a mid-range magnitude (drawn between a quarter and three quarters of the way from its
no-fault value to the far end of its range) from a random onset, and incipient (full magnitude
after 10 s) from a random onset; healthy missions give the false alarms. Printed:

- detection delay of the abrupt faults (median, p90): first detection minus the onset;
- false alarms per hour of healthy stream (healthy missions, and faulty ones before their onset);
- isolation accuracy as LiU-ICE defines it: the mean posterior on the true kind over every sample
  after the detection (0 for a run never detected), over the abrupt runs;
- kind right at the run's end (the summary's kind), abrupt runs;
- onset error (p90) of the abrupt runs' summary onset;
- incipient faults detected before they reach half their magnitude;
- the same figures from when each fault first shows: a fault that acts on a closed valve (the
  bypass valve's orifice or set pressure while the pump's pressure stays below it) moves no signal
  until the valve opens. Each faulty run is simulated twice more without sensor noise, with its
  fault and without it (the same draws); the fault *shows* at the first sample from its onset where
  the two differ by a whitened chi^2 of 1 over the fitted signals (one sensor noise, default
  sensors), and an incipient fault is *observable before half its magnitude* when that chi^2 summed
  from its onset to half its magnitude reaches the detector's threshold (what a detector knowing
  the fault's exact effect would need). Detection delay and onset error are printed from the onset
  and from when the fault shows; incipient detection over all runs and over the observable ones;
- time per sample (median, p99) of the monitor's update, as a ratio to the 5 ms sample period too,
  and its CPU time (the same without the waits for a core on a shared machine).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import math
import os
import tempfile
from collections import defaultdict

import numpy as np

from fuelsim import stream as live
from fuelsim.model.sensors import default_sensor_model
from fuelsim.monitor import Monitor
from fuelsim.monitor.estimator import HEALTHY, INPUT_SIGNALS
from fuelsim.monitor.hypotheses import circuit_kinds

SEED_BASE = 90_000  # held out: no test uses these dataset seeds
NAMES = live.REFERENCE.signal_names
SENSORS = default_sensor_model(NAMES)
INCIPIENT_S = 10.0  # an incipient fault's ramp to its full magnitude


def mid_range(kind, u: float) -> float:
    """A magnitude a fraction 0.25 + 0.5 u of the way from the kind's no-fault value to its far end
    (geometric for a leak area set over decades)."""
    far = kind.upper if abs(kind.upper - kind.neutral) >= abs(kind.neutral - kind.lower) else kind.lower
    fraction = 0.25 + 0.5 * u
    if kind.law.value == "set" and kind.lower > 0:
        return float(kind.neutral * (far / kind.neutral) ** fraction)
    return float(kind.neutral + fraction * (far - kind.neutral))


def case_scenario(kind, magnitude: float, onset: float, profile: str, duration_s: float) -> str:
    text = f'throttle = "random"\nspeed = "random"\nduration = {duration_s}\n'
    if kind is None:
        return text
    text += f'[[faults]]\ncomponent = "{kind.component}"\nkind = "{kind.kind}"\nmagnitude = {magnitude!r}\n'
    text += f'onset = {onset!r}\nprofile = "{profile}"\n'
    return text + (f"duration = {INCIPIENT_S}\n" if profile == "incipient" else "")


def simulate(case: dict, kind, magnitude: float, sensor_noise: str):
    """The case's run with `kind` at `magnitude` (the same mission and draws whatever the magnitude)."""
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "case.toml")
        with open(path, "w") as fh:
            fh.write(case_scenario(kind, magnitude, case["onset"], case["profile"], case["duration"]))
        request = live.stream_request(scenario=path, runs=1, seed=case["seed"], healthy_runs=0,
                                      sensor_noise=sensor_noise)  # fmt: skip
        return next(live.simulate_runs(request))


def visibility(case: dict, kind, threshold: float) -> tuple[float | None, bool]:
    """(when the fault first shows, whether an incipient one is observable before half its magnitude):
    the noise-free run with the fault against the same run without it (module docstring)."""
    faulty, clean = simulate(case, kind, case["magnitude"], "off"), simulate(case, kind, kind.neutral, "off")
    fitted = [i for i, n in enumerate(NAMES) if n not in INPUT_SIGNALS]
    std = SENSORS.std(NAMES, np.abs(clean.signals))[:, fitted]
    variance = std**2 + SENSORS.resolution(NAMES)[fitted] ** 2 / 12
    chi2 = (((faulty.signals - clean.signals)[:, fitted]) ** 2 / variance).sum(axis=1)
    after = faulty.time_s >= case["onset"]
    shows = np.flatnonzero(after & (chi2 >= 1.0))
    half = after & (faulty.time_s < case["onset"] + INCIPIENT_S / 2)
    return (float(faulty.time_s[shows[0]]) if len(shows) else None), bool(chi2[half].sum() >= threshold)


def run_case(case: dict) -> dict:
    """Stream one mission into a fresh monitor; what the scores need."""
    kinds = {k.key: k for k in circuit_kinds()}
    kind = kinds.get(case["kind"])
    run = simulate(case, kind, case["magnitude"], "default")
    monitor = Monitor()
    shows, observable = visibility(case, kind, monitor.threshold) if kind is not None else (None, False)
    monitor.start_run(0)
    true_index = monitor.kind_names.index(case["kind"]) if kind is not None else 0
    events, posterior_after = [], []
    for t, row in zip(run.time_s.tolist(), run.signals.tolist(), strict=True):
        events += monitor.update({"run": 0, "t": t, "signals": dict(zip(NAMES, row, strict=True))})
        if monitor.detected_t is not None:
            if monitor.bank is not None:
                posterior_after.append(float(monitor.posterior()[true_index]))
            else:
                posterior_after.append(1.0 if monitor.isolated == case["kind"] else 0.0)
    summary = monitor.summary()
    detections = [e["t"] for e in events if e["event"] == "detected"]
    return {
        **case,
        "detections": detections,
        "summary_kind": summary["kind"],
        "summary_onset": summary["onset_s"],
        "isolation": float(np.mean(posterior_after)) if posterior_after else 0.0,
        "timings": np.array(monitor.timings),
        "cpu_timings": np.array(monitor.cpu_timings),
        "hours": (run.time_s[-1] if kind is None else case["onset"]) / 3600.0,
        "shows": shows,
        "observable": observable,
    }


def cases(runs_per_kind: int, healthy_minutes: float, duration_s: float) -> list[dict]:
    rng = np.random.default_rng(SEED_BASE)
    out, seed = [], SEED_BASE
    for kind in circuit_kinds():
        for profile in ("abrupt", "incipient"):
            for _ in range(runs_per_kind):
                seed += 1
                onset = float(np.round(rng.uniform(0.25, 0.6) * duration_s, 3))
                out.append({"kind": kind.key, "magnitude": mid_range(kind, float(rng.random())), "onset": onset,
                            "profile": profile, "duration": duration_s, "seed": seed})  # fmt: skip
    for _ in range(max(1, math.ceil(healthy_minutes * 60 / duration_s))):
        seed += 1
        out.append({"kind": HEALTHY, "magnitude": 0.0, "onset": 0.0, "profile": "abrupt", "duration": duration_s,
                    "seed": seed})  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs-per-kind", type=int, default=5)
    parser.add_argument("--healthy-minutes", type=float, default=30.0)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per mission")
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    todo = cases(args.runs_per_kind, args.healthy_minutes, args.duration)
    if args.jobs > 1:
        with cf.ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(run_case, todo))
    else:
        results = [run_case(c) for c in todo]

    abrupt = [r for r in results if r["profile"] == "abrupt" and r["kind"] != HEALTHY]
    incipient = [r for r in results if r["profile"] == "incipient"]
    healthy = [r for r in results if r["kind"] == HEALTHY]
    false_alarms = sum(len(r["detections"]) for r in healthy)
    false_alarms += sum(1 for r in abrupt + incipient if r["detections"] and r["detections"][0] < r["onset"])
    hours = sum(r["hours"] for r in results)
    delays = [r["detections"][0] - r["onset"] for r in abrupt if r["detections"] and r["detections"][0] >= r["onset"]]
    missed = [r for r in abrupt if not (r["detections"] and r["detections"][0] >= r["onset"])]
    onset_errors = [abs(r["summary_onset"] - r["onset"]) for r in abrupt if r["summary_onset"] is not None]
    timings = np.concatenate([r["timings"] for r in results]) * 1e3
    cpu_timings = np.concatenate([r["cpu_timings"] for r in results]) * 1e3

    counts = f"{len(abrupt)} abrupt, {len(incipient)} incipient and {len(healthy)} healthy missions"
    print(f"{counts} of {args.duration:g} s (random throttle and speed, default sensors, seeds from {SEED_BASE + 1})")
    if delays:
        print(f"detection delay (abrupt): median {np.median(delays):.3f} s, p90 {np.percentile(delays, 90):.3f} s; "
              f"{len(missed)} of {len(abrupt)} not detected after their onset")  # fmt: skip
    print(f"false alarms: {false_alarms} in {hours:.2f} h of healthy stream ({false_alarms / hours:.2f} per hour)")
    for r in results:
        early = [t for t in r["detections"] if r["kind"] == HEALTHY or t < r["onset"]]
        if early:
            print(f"  false alarm: seed {r['seed']} ({r['kind']}, onset {r['onset']:g} s) at t = {early[0]:.3f} s, "
                  f"ends as {r['summary_kind']}")  # fmt: skip
    if abrupt:  # --runs-per-kind 0: healthy missions only, the false alarms and the time per sample
        print(f"isolation accuracy (mean posterior on the true kind after detection): "
              f"{np.mean([r['isolation'] for r in abrupt]):.3f}")  # fmt: skip
        print(f"kind right at the run's end (abrupt): {np.mean([r['summary_kind'] == r['kind'] for r in abrupt]):.3f}")
    if onset_errors:
        print(
            f"onset error (abrupt): median {np.median(onset_errors):.3f} s, p90 {np.percentile(onset_errors, 90):.3f} s"
        )
    early = [r for r in incipient if r["detections"] and r["onset"] <= r["detections"][0] < r["onset"] + 5.0]
    if incipient:
        print(f"incipient detected before half their magnitude: {len(early)} of {len(incipient)}")
    print_from_shows(abrupt, incipient, early)
    print(
        f"time per sample: median {np.median(timings):.3f} ms, p99 {np.percentile(timings, 99):.3f} ms "
        f"({np.median(timings) / 5.0:.3f} and {np.percentile(timings, 99) / 5.0:.3f} of the 5 ms sample period); "
        f"CPU time: median {np.median(cpu_timings):.3f} ms, p99 {np.percentile(cpu_timings, 99):.3f} ms"
    )
    per_kind, early_kind = defaultdict(list), defaultdict(list)
    for r in abrupt:
        per_kind[r["kind"]].append(r)
    early_ids = {id(r) for r in early}
    for r in incipient:
        early_kind[r["kind"]].append(id(r) in early_ids)
    observable_kind = defaultdict(int)
    for r in incipient:
        observable_kind[r["kind"]] += r["observable"]
    head = f"{'kind':30s} {'detected':>8s} {'delay_s':>8s} {'shows_s':>8s} {'isolation':>9s} {'end_right':>9s}"
    print(f"{head} {'incipient (observable)':>22s}  wrong ends")
    for key, rows in per_kind.items():
        delay = [r["detections"][0] - r["onset"] for r in rows if r["detections"] and r["detections"][0] >= r["onset"]]
        shows = [r["shows"] - r["onset"] for r in rows if r["shows"] is not None]
        print(
            f"{key:30s} {len(delay):4d}/{len(rows):<3d} {np.median(delay) if delay else math.nan:8.3f} "
            f"{np.median(shows) if shows else math.nan:8.3f} "
            f"{np.mean([r['isolation'] for r in rows]):9.3f} {np.mean([r['summary_kind'] == key for r in rows]):9.3f} "
            f"{sum(early_kind[key]):8d}/{len(early_kind[key]):<3d} ({observable_kind[key]:d} obs.)    "
            f"{', '.join(sorted({r['summary_kind'] for r in rows if r['summary_kind'] != key}))}"
        )


def print_from_shows(abrupt: list[dict], incipient: list[dict], early: list[dict]) -> None:
    """The abrupt runs' detection delay and onset error counted from when the fault first shows, and
    the incipient runs detected before half their magnitude among those observable by then
    (module docstring)."""
    shown = [r for r in abrupt if r["shows"] is not None]
    late = [r for r in shown if r["shows"] - r["onset"] > 0.05]
    delays = [r["detections"][0] - r["shows"] for r in shown if r["detections"] and r["detections"][0] >= r["onset"]]
    errors = [abs(r["summary_onset"] - r["shows"]) for r in shown if r["summary_onset"] is not None]
    if abrupt:
        named = ", ".join(f"{r['kind']} +{r['shows'] - r['onset']:.2f} s" for r in late) or "none"
        print(f"abrupt faults that show more than 0.05 s after their onset (a closed valve's): {len(late)} of "
              f"{len(abrupt)} ({named}); {len(abrupt) - len(shown)} never show")  # fmt: skip
    if delays:
        print(f"  from when the fault shows: detection delay median {np.median(delays):.3f} s, "
              f"p90 {np.percentile(delays, 90):.3f} s")  # fmt: skip
    if errors:
        print(f"  from when the fault shows: onset error median {np.median(errors):.3f} s, "
              f"p90 {np.percentile(errors, 90):.3f} s")  # fmt: skip
    if incipient:
        observable = [r for r in incipient if r["observable"]]
        early_ids = {id(r) for r in early}
        hidden = [r for r in incipient if not r["observable"]]
        named = ", ".join(f"{r['kind']} seed {r['seed']}" for r in hidden) or "none"
        print(f"incipient observable before half their magnitude: {len(observable)} of {len(incipient)} (not: "
              f"{named}); detected before it: {sum(id(r) in early_ids for r in observable)} of the "
              f"{len(observable)}")  # fmt: skip


if __name__ == "__main__":
    main()
