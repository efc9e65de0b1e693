"""The three layers import one way: tpvp knows nothing of HTTP; no installed top-level package
has a generic name."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_importing_the_library_loads_no_http_stack():
    code = (
        "import sys, tpvp, tpvp.data.readers, tpvp.data.series, tpvp.viewspace, tpvp.metrics, "
        "tpvp.raycast, tpvp.sim.scanner, tpvp.cli\n"
        "import importlib\n"
        "for m in ('tpvp.registration', 'tpvp.inflation', 'tpvp.nbv', 'tpvp.visibility', "
        "'tpvp.setcover', 'tpvp.path', 'tpvp.cycle'):\n"
        "    try: importlib.import_module(m)\n"
        "    except ModuleNotFoundError as e:\n"
        "        if e.name != m: raise\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('fastapi', 'httpx', 'starlette', 'uvicorn', 'service', 'clients', 'sqlalchemy', "
        "'tpvp_service', 'tpvp_scanner', 'tpvp_client'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def _absolute_imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module)
    return names


def test_no_module_imports_the_folder_names():
    """``service/`` and ``clients/`` install as tpvp_service and tpvp_scanner (the SDK as
    tpvp_client): an import of the folder name would only work from the checkout's root, and
    ``tpvp_scanner.tpvp_client`` only in an editable install (the SDK has one name)."""
    files = [p for folder in ("tpvp", "service", "clients", "tests", "scripts") for p in (ROOT / folder).rglob("*.py")]
    assert len(files) > 100
    bad = sorted(f"{p.relative_to(ROOT)}: {name}" for p in files for name in _absolute_imports(p)
                 if name.split(".")[0] in ("service", "clients") or name.startswith("tpvp_scanner.tpvp_client"))
    assert bad == []


def test_installed_import_names():
    from importlib import metadata

    import tpvp_client
    import tpvp_scanner
    import tpvp_service

    assert Path(tpvp_service.__file__).parent == ROOT / "service"
    assert Path(tpvp_scanner.__file__).parent == ROOT / "clients"
    assert Path(tpvp_client.__file__).parent == ROOT / "clients" / "tpvp_client"
    top = {name for name in (metadata.distribution("tpvp").read_text("top_level.txt") or "").split()}
    assert top == {"tpvp", "tpvp_service", "tpvp_scanner"}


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
