"""The three layers import one way: tpvp knows nothing of HTTP."""

import subprocess
import sys


def test_importing_the_library_loads_no_http_stack():
    code = (
        "import sys, tpvp, tpvp.data.readers, tpvp.data.series, tpvp.viewspace, tpvp.metrics, "
        "tpvp.raycast, tpvp.sim.scanner, tpvp.cli\n"
        "import importlib\n"
        "for m in ('tpvp.registration', 'tpvp.inflation', 'tpvp.nbv', 'tpvp.visibility', "
        "'tpvp.setcover', 'tpvp.path', 'tpvp.planner'):\n"
        "    try: importlib.import_module(m)\n"
        "    except ModuleNotFoundError as e:\n"
        "        if e.name != m: raise\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('fastapi', 'httpx', 'starlette', 'uvicorn', 'service', 'clients', 'sqlalchemy'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_scan_command_prints_what_it_saw():
    out = subprocess.run([sys.executable, "-m", "tpvp.cli", "scan", "--view-space", "sphere"],
                         capture_output=True, text=True, check=True)
    lines = out.stdout.strip().splitlines()
    assert lines[0].split()[:3] == ["plant", "space", "views"]
    rows = [line.split() for line in lines[1:]]
    assert {r[0] for r in rows} == {"maize/1649057232", "tomato/03-10"}
    for r in rows:
        views, gt, visible, first = int(r[2]), int(r[3]), int(r[4]), float(r[5])
        assert views == 63 and 0 < visible <= gt and 0 < first < 100


def test_cli_reports_bad_input_without_a_traceback(tmp_path):
    out = subprocess.run([sys.executable, "-m", "tpvp.cli", "scan", "--dataset", str(tmp_path / "none")],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert "does not exist" in out.stderr and "Traceback" not in out.stderr
