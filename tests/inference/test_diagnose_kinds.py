"""`diagnose --kinds`: every circuit fault kind and the sensor kinds on every signal as hypotheses,
abrupt, incipient or intermittent, with magnitude and timing fitted through the varying
sensitivities (issues 9 and 21, docs/model.md#diagnose-kinds)."""

from __future__ import annotations

import dataclasses
import json

import pytest
from typer.testing import CliRunner

from fuelsim.cli import app
from fuelsim.faults.catalogue import HEALTHY, get_fault
from fuelsim.faults.kinds import KINDS, FaultSpec, get_kind
from fuelsim.faults.profiles import Profile
from fuelsim.inference import diagnose as diagnosis_module
from fuelsim.inference import screen as screens
from fuelsim.inference.diagnose import KIND_TERMS, diagnose
from fuelsim.inference.hypotheses import CIRCUIT_KINDS, SENSOR_SIGNALS
from fuelsim.inference.measurements import from_signals
from fuelsim.model.inputs import NoiseMode
from fuelsim.model.sensors import default_sensor_model
from fuelsim.pipeline.runs import plan_run, simulate_run
from fuelsim.solver.backends import get_solver
from fuelsim.solver.base import options_for

runner = CliRunner()


@pytest.fixture(scope="module")
def solver():
    return get_solver(options_for("trapezoid"))


def measured(solver, spec: FaultSpec | None, fault: str = "healthy", index: int = 3, seed: int = 7):
    """A run with the default sensors and motor noise, and `spec` as its further fault."""
    sensors = default_sensor_model(solver.model.signal_names)
    extra = () if spec is None else (spec,)
    plan = plan_run(index, seed, get_fault(fault), 0, {}, NoiseMode.independent, sensors, extra=extra)
    return from_signals(simulate_run(plan, solver), sensors, run=index), plan


def test_the_kind_hypotheses_are_the_circuit_and_sensor_kinds_with_their_profiles():
    circuit = {k.key for k in CIRCUIT_KINDS}
    # the motor's kinds change the logged speed the inputs are rebuilt from; they are not fitted; a physics
    # part's kinds are hypotheses only for a log with that part (tests/inference/test_physics_inference.py)
    assert circuit == {k.key for k in KINDS if k.component not in ("motor", "sensor") and not k.part}
    assert "reservoir.low_boost_pressure" not in circuit and "inlet_filter.clogging" not in circuit
    assert len(circuit) == 10
    terms = {(t.kind.key, t.profile.value, t.signal) for t in KIND_TERMS}
    profiles = ("abrupt", "incipient", "intermittent")
    expected = {(key, p, None) for key in circuit for p in profiles}
    expected |= {(k, p, s) for k in ("sensor.bias", "sensor.gain") for p in profiles for s in SENSOR_SIGNALS}
    expected |= {("sensor.drift", p, s) for p in ("abrupt", "intermittent") for s in SENSOR_SIGNALS}
    assert terms == expected
    assert "RPM_Motor" not in SENSOR_SIGNALS and "Signal_Throttle" not in SENSOR_SIGNALS


def test_the_screen_finds_an_onset_whose_first_order_effect_is_nil(solver):
    """A check valve held open: raising its cracking pressure changes nothing to first order (the
    tangent is zero), so only the secant sees it; it once vanished under a ridge scaled by the
    nuisances' columns."""
    spec = FaultSpec(get_kind("check_valve", "stuck"), 3e5, Profile("abrupt", 14.1))
    measurement, _ = measured(solver, spec)
    healthy_fit, _ = diagnosis_module._fit(measurement, solver, diagnosis_module.HEALTHY_HYPOTHESIS)
    lin = screens.linearise(measurement, solver, healthy_fit.estimates, healthy_fit.weights, CIRCUIT_KINDS)
    found = screens.screen_circuit(lin, measurement, solver, CIRCUIT_KINDS)
    best = min(found, key=lambda c: c.chi2)
    assert (best.term.kind.key, best.term.profile.value) == ("check_valve.stuck", "abrupt")
    assert abs(best.start["onset_s"] - 14.1) < 0.011
    assert best.start["magnitude"] == pytest.approx(3e5, rel=0.05)
    assert best.chi2 < lin.chi2 - 1000  # far better than healthy


CASES = [
    # kind, magnitude, profile, signal (bench/diagnose_kinds.py tries every kind)
    ("fmu.orifice", 0.7, Profile("abrupt", 12.3), None),
    ("pump.wear", 0.8, Profile("incipient", 9.0, duration_s=8.0), None),
    ("sensor.bias", 5e4, Profile("abrupt", 11.0), "p_FMU"),
]


@pytest.mark.parametrize(("key", "magnitude", "profile", "signal"), CASES, ids=[c[0] for c in CASES])
def test_diagnose_names_the_kind_and_fits_its_magnitude_and_onset(solver, key, magnitude, profile, signal):
    kind = get_kind(*key.split("."))
    measurement, plan = measured(solver, FaultSpec(kind, magnitude, profile, signal))
    diagnosis = diagnose(measurement, solver, kinds=True)
    best = diagnosis.ranking[0]
    label = key + (f"@{signal}" if signal else "")
    assert (best.fault, best.profile) == (label, profile.kind.value), [
        (r.label, r.probability) for r in diagnosis.ranking[:4]
    ]
    assert best.probability > 0.99 and best.converged
    assert best.residual_rms == pytest.approx(1.0, abs=0.03)  # at the sensors' noise
    assert sum(r.probability for r in diagnosis.ranking) == pytest.approx(1.0)
    # the magnitude to 1 % (0.5 % of the kind's range), the onset to one sample (abrupt) or 0.1 s (incipient)
    assert best.fitted["magnitude"] == pytest.approx(magnitude, rel=0.01, abs=0.005 * (kind.upper - kind.lower))
    assert abs(best.fitted["onset_s"] - profile.onset_s) < (0.0051 if profile.kind.value == "abrupt" else 0.1)
    if profile.duration_s is not None:
        assert best.fitted["duration_s"] == pytest.approx(profile.duration_s, abs=0.2)
    for name in ("pump_eta_vol", "chamber_pressure"):  # the nuisances at the run's draws
        assert best.fitted[name] == pytest.approx(plan.parameters[name], rel=0.01)
    (fault,) = best.faults
    assert fault["fault"] == label and fault["profile"] == profile.kind.value and fault["signal"] == signal
    assert best.at_bound == () and best.unidentified == ()


def test_a_healthy_run_stays_healthy_with_the_kinds(solver):
    measurement, _ = measured(solver, None, index=4)
    diagnosis = diagnose(measurement, solver, kinds=True)
    assert diagnosis.best == "healthy" and diagnosis.ranking[0].probability > 0.99
    # no kind lowers the healthy fit's chi^2 by 20 to first order: none is worth a fit
    assert set(diagnosis.screened_out) == {f"{t.label} ({t.profile.value})" for t in KIND_TERMS}
    assert all(r.profile is None for r in diagnosis.ranking)


def test_a_paper_fault_from_the_start_stays_the_catalogues(solver):
    """The catalogue's pump_displacement has one magnitude (no Occam penalty for it); the pump wear
    kind with the same displacement from t = 0 has to pay for its free magnitude and onset."""
    measurement, _ = measured(solver, None, fault="pump_displacement", index=5)
    diagnosis = diagnose(measurement, solver, kinds=True)
    assert diagnosis.best == "pump_displacement"
    wear = next(r for r in diagnosis.ranking if r.fault == "pump.wear" and r.profile == "abrupt")
    assert wear.fitted["magnitude"] == pytest.approx(35.0 / 40.7, rel=0.01)  # the same fault, fitted
    assert wear.fitted["onset_s"] < 1.0


@pytest.fixture(scope="module")
def scenario_dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("kinds")
    scenario = folder / "sov.toml"
    scenario.write_text(
        'runs = 1\nhealthy_runs = 0\nseed = 4\n\n[[faults]]\ncomponent = "sov"\nkind = "partial_closure"\n'
        "magnitude = 0.6\nonset = 17.5\n"
    )
    out = folder / "sov.h5"
    result = runner.invoke(app, ["run", "--scenario", str(scenario), "--out", str(out), "--sensor-noise", "default"])
    assert result.exit_code == 0, result.output
    return out


def test_cli_diagnose_kinds_on_a_schema_v2_run(scenario_dataset):
    """--run-range with --kinds: the dataset's /faults name the truth, and the confusion table has the kind."""
    result = runner.invoke(app, ["diagnose", str(scenario_dataset), "--run-range", "0:1", "--kinds", "--json"])
    assert result.exit_code == 0, result.output
    document = json.loads(result.output)
    (run,) = document["runs"]
    best = run["ranking"][0]
    assert (best["fault"], best["profile"]) == ("sov.partial_closure", "abrupt")
    assert best["fitted"]["magnitude"] == pytest.approx(0.6, abs=0.004)
    assert best["fitted"]["onset_s"] == pytest.approx(17.5, abs=0.0051)
    assert run["true_fault"] == "sov.partial_closure" and document["accuracy"] == 1.0
    assert document["confusion"] == {"sov.partial_closure": {"sov.partial_closure": 1}}
    fitted = {f"{r['fault']} ({r['profile']})" for r in run["ranking"] if r["profile"] and " + " not in r["fault"]}
    assert fitted.isdisjoint(run["screened_out"])
    assert fitted | set(run["screened_out"]) == {f"{t.label} ({t.profile.value})" for t in KIND_TERMS}
    catalogue = [r for r in run["ranking"] if r["profile"] is None]
    assert len(catalogue) == 10  # the catalogue's hypotheses are ranked with the kinds
    assert all(isinstance(r["at_bound"], list) and isinstance(r["unidentified"], list) for r in run["ranking"])


def test_a_kind_is_printed_with_its_profile():
    ranked = diagnosis_module.Ranked("sov.partial_closure", 0.9, 1.0, {}, 1.0, True, "abrupt")
    assert ranked.label == "sov.partial_closure (abrupt)"
    assert dataclasses.replace(ranked, fault="healthy", profile=None).label == "healthy"


def test_without_kinds_the_diagnosis_is_the_catalogues(solver):
    measurement, _ = measured(solver, None, index=4)
    diagnosis = diagnose(measurement, solver)
    assert all(r.profile is None for r in diagnosis.ranking) and diagnosis.screened_out == ()
    assert len(diagnosis.ranking) == 10
    assert HEALTHY.name == diagnosis.best


def test_a_run_longer_than_the_reference_is_diagnosed(tmp_path):
    """Runs of any duration (chained sensitivities): a healthy 40 s run is named healthy."""
    scenario = tmp_path / "long.toml"
    scenario.write_text("runs = 1\nhealthy_runs = 1\nduration = 40.0\n")
    out = tmp_path / "long.h5"
    assert (
        runner.invoke(
            app, ["run", "--scenario", str(scenario), "--out", str(out), "--sensor-noise", "default"]
        ).exit_code
        == 0
    )
    result = runner.invoke(app, ["diagnose", str(out), "--run", "0", "--kinds", "--json"])
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    assert document["ranking"][0]["fault"] == "healthy" and document["ranking"][0]["probability"] > 0.99


def test_a_ramp_cut_by_the_runs_end_is_reported_as_unidentified(solver):
    """A wear ramp still rising at the run's end shows only its slope: the fit says so instead of
    reporting a magnitude and duration it cannot tell apart."""
    from fuelsim.faults.profiles import ProfileKind
    from fuelsim.inference.fault_fit import fit_terms
    from fuelsim.inference.hypotheses import Term

    kind = get_kind("pump", "wear")
    measurement, _ = measured(solver, FaultSpec(kind, 0.6, Profile("incipient", 20.0, duration_s=40.0)))
    healthy_fit, _ = diagnosis_module._fit(measurement, solver, diagnosis_module.HEALTHY_HYPOTHESIS)
    fit = fit_terms(
        measurement, solver, [Term(kind, ProfileKind.incipient)], dict(healthy_fit.estimates), healthy_fit.weights,
        diagnosis_module.theta_priors(diagnosis_module.HEALTHY_HYPOTHESIS),
        [{"magnitude": 0.8, "onset_s": 20.0, "duration_s": 20.0}],
    )  # fmt: skip
    values = fit.values["pump.wear"]
    assert values["onset_s"] == pytest.approx(20.0, abs=0.2)
    slope = (1.0 - values["magnitude"]) / values["duration_s"]
    assert slope == pytest.approx(0.4 / 40.0, rel=0.05)  # the slope is what the data tell
    assert any("cut by the run's end" in note for note in fit.unidentified), fit.unidentified


def test_values_at_a_bound_and_unidentified_directions_are_printed():
    from fuelsim.cli.inference import _caveats, _ranking_rows

    ranked = diagnosis_module.Ranked(
        "prv.leakage", 0.9, 1.0, {"pump_eta_vol": 0.5, "magnitude": 1e-5}, 1.0, True, "abrupt",
        at_bound=("pump_eta_vol",), unidentified=("magnitude: not determined by the data",),
    )  # fmt: skip
    diagnosis = diagnosis_module.Diagnosis(0, (ranked,), ())
    (row,) = _ranking_rows(diagnosis)
    assert row[-1] == "pump_eta_vol=0.5[at bound] magnitude=1e-05"
    assert _caveats(diagnosis) == [
        "prv.leakage (abrupt): at the bound of its range: pump_eta_vol",
        "prv.leakage (abrupt): magnitude: not determined by the data",
    ]
    assert diagnosis.to_json()["ranking"][0]["at_bound"] == ["pump_eta_vol"]
    assert diagnosis.explained and diagnosis.to_json()["explained"] is True


def test_a_best_fit_far_above_the_noise_is_said_to_explain_nothing():
    """A 50 % SOV closure whose far screen let no fit of it through was named healthy at p = 1 with a
    residual RMS of 47: the ranking then compares poor fits, and says so."""
    from fuelsim.cli.inference import _caveats

    ranked = diagnosis_module.Ranked("healthy", 1.0, -7.3e7, {}, 47.0, True, None)
    diagnosis = diagnosis_module.Diagnosis(0, (ranked,), ())
    assert not diagnosis.explained and diagnosis.to_json()["explained"] is False
    (line,) = _caveats(diagnosis)
    assert line.startswith("no hypothesis explains the data: the best fit leaves them at 47 times their noise")


def test_the_truth_of_a_v2_file_is_its_faults_table(tmp_path):
    """Two faults of a run are its truth, in name order, and a pair diagnosed in either order matches."""
    from fuelsim.inference.survey import canonical, true_faults

    scenario = tmp_path / "two.toml"
    scenario.write_text(
        'runs = 1\nhealthy_runs = 0\nseed = 4\n\n[[faults]]\ncomponent = "sov"\nkind = "partial_closure"\n'
        'magnitude = 0.6\nonset = 17.5\n\n[[faults]]\ncomponent = "sensor"\nkind = "bias"\nsignal = "p_FMU"\n'
        "magnitude = 1e4\nonset = 5.0\n"
    )
    out = tmp_path / "two.h5"
    result = runner.invoke(app, ["run", "--scenario", str(scenario), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert true_faults(out, [0]) == ["sensor.bias@p_FMU + sov.partial_closure"]
    assert canonical("sov.partial_closure + sensor.bias@p_FMU") == "sensor.bias@p_FMU + sov.partial_closure"
