"""The examples run as a user runs them, and say what they promise."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _run(script: str, *args: str, cwd: Path) -> str:
    done = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_identify_pump_leakage(tmp_path):
    out = _run("identify_pump_leakage.py", "--out", "fit.png", cwd=tmp_path)
    assert "converged: True" in out
    eta = re.search(r"pump_eta_vol\s+truth (\S+)\s+estimate (\S+) \+- (\S+)", out)
    truth, estimate, error = (float(v) for v in eta.groups())
    assert abs(estimate - truth) < 0.005 and abs(estimate - truth) < 4 * error
    assert (tmp_path / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_gradient_check(tmp_path):
    out = _run("gradient_check.py", "--params", "pump_eta_vol", cwd=tmp_path)
    row = re.search(r"^pump_eta_vol\s+(\S+)\s+(\S+)$", out, re.MULTILINE)
    versus_differences, versus_idas = (float(v) for v in row.groups())
    assert versus_differences < 1e-6 and versus_idas < 1e-6


def test_fmu_fault_injection(tmp_path):
    out = _run("fmu_fault_injection.py", "--out", "fault.png", cwd=tmp_path)
    plateau = dict(re.findall(r"^(\w+)\s+healthy .*\(([+-][0-9.]+)%\)$", out, re.MULTILINE))
    assert float(plateau["p_FMU"]) < -30 and float(plateau["Flow_Engine1"]) < -30  # half the metering area
    assert abs(float(plateau["p_Pump"])) < 1  # the bypass holds the pump pressure
    assert (tmp_path / "fault.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fault.png"]
