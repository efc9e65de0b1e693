"""``make bootstrap`` prints one line per step and keeps what the installers print in a log."""

import subprocess
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run_step(tmp_path: Path, command: str) -> subprocess.CompletedProcess:
    script = f'set -euo pipefail\nLOG="{tmp_path}/venv/bootstrap.log"\n. scripts/bootstrap_step.sh\n{command}\n'
    return subprocess.run(["bash", "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=30)


def test_a_step_prints_one_line_and_logs_the_installers_output(tmp_path):
    done = _run_step(tmp_path, 'step "installing things" sh -c \'for i in $(seq 200); do echo "noise $i"; '
                               'echo "warn $i" >&2; done\'')
    assert done.returncode == 0
    assert done.stdout == "bootstrap: installing things\n"
    assert done.stderr == ""
    log = (tmp_path / "venv" / "bootstrap.log").read_text()
    assert "noise 200" in log and "warn 200" in log
    assert ": installing things" in log


def test_a_failing_step_stops_and_shows_the_logs_tail(tmp_path):
    done = _run_step(tmp_path, 'step "breaking" sh -c \'for i in $(seq 100); do echo "line $i"; done; exit 3\'\n'
                               'echo "not reached"')
    assert done.returncode == 1
    assert "not reached" not in done.stdout
    assert "bootstrap: failed: breaking" in done.stderr
    assert "line 100" in done.stderr and "line 60" not in done.stderr  # the last 30 lines


def test_licences_are_spdx_strings():
    """A table-style licence makes setuptools print a deprecation banner per build (dozens of lines)."""
    for path in (ROOT / "pyproject.toml", ROOT / "clients" / "pyproject.toml"):
        project = tomllib.loads(path.read_text())["project"]
        assert project["license"] == "MIT", path
