"""The SDK installed alone (``pip install ./clients``) in a fresh virtual environment: none of
the server's or the library's heavy dependencies come with it, and it runs a real planning cycle
against a running service, with the same result as the SDK of the project's environment."""

from __future__ import annotations

import json
import shutil
import subprocess
import venv
from pathlib import Path

import numpy as np
import pytest

import tpvp_client as tc

ROOT = Path(__file__).resolve().parents[2]

#: What a robot controller must not get from installing the SDK.
HEAVY = ("torch", "open3d", "fastapi", "sqlalchemy", "psycopg", "scipy", "ortools", "uvicorn",
         "tpvp", "tpvp_service", "tpvp_scanner", "service", "clients")

CHECK = """
import importlib.util, json, sys
present = [name for name in sys.argv[1:] if importlib.util.find_spec(name) is not None]
import tpvp_client
loaded = sorted({m.split(".")[0] for m in sys.modules} & set(sys.argv[1:]))
try:
    tpvp_client.Client.in_process()
    in_process = "no error"
except ImportError as exc:
    in_process = str(exc)
print(json.dumps({"present": present, "loaded": loaded, "in_process": in_process,
                  "file": tpvp_client.__file__}))
"""

CYCLE = """
import json, sys
import tpvp_client as tc
base_url, api_key, plant, prior_path, obs_path = sys.argv[1:]
with tc.Client(base_url, api_key=api_key, timeout=300) as client:
    client.put_prior(plant, tc.read_cloud(prior_path), label="03-05")
    reg = client.register(plant, tc.read_cloud(obs_path))
    plan = client.plan(plant, tc.ViewSpaceSpec.preset("hemisphere", n=32), registration_id=reg.id,
                       visited=["17", "4"], current_view="4", include_path=True,
                       config={"setcover": {"deterministic": True}})
    again = client.get_plan(plant, plan.id)
print(json.dumps({"views": plan.view_ids, "coverage": plan.predicted_coverage,
                  "order": plan.path.order, "cost": plan.path.total_cost,
                  "chamfer_after": reg.chamfer_after, "same_on_read": again == plan}))
"""


@pytest.fixture(scope="module")
def sdk_python(tmp_path_factory) -> Path:
    """The python of a fresh venv holding only the SDK and its dependencies (from the index)."""
    env_dir = tmp_path_factory.mktemp("sdk-venv")
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    # a copy of clients/: pip builds in the source folder and would leave build/ in the checkout
    source = tmp_path_factory.mktemp("sdk-source") / "clients"
    shutil.copytree(ROOT / "clients", source, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"))
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", str(source)], check=True, timeout=600, cwd=env_dir)
    return python


def _run(python: Path, code: str, *args: str, cwd: Path) -> dict:
    # cwd outside the checkout: nothing of the repository is importable by accident
    out = subprocess.run([str(python), "-c", code, *args], capture_output=True, text=True, timeout=600, cwd=cwd)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.slow
def test_sdk_alone_has_no_heavy_dependencies(sdk_python, tmp_path):
    report = _run(sdk_python, CHECK, *HEAVY, cwd=tmp_path)
    assert report["present"] == [] and report["loaded"] == []
    assert "site-packages" in report["file"]  # the installed copy, not the checkout
    assert 'pip install "tpvp-client[local]"' in report["in_process"]


@pytest.mark.slow
def test_sdk_alone_runs_a_cycle_like_the_project_sdk(sdk_python, tmp_path, service, client, tomato_case):
    np.save(tmp_path / "prior.npy", tomato_case["prior"])
    np.save(tmp_path / "observation.npy", tomato_case["observation"])
    alone = _run(sdk_python, CYCLE, service.base_url, service.api_key, "sdk-alone",
                 str(tmp_path / "prior.npy"), str(tmp_path / "observation.npy"), cwd=tmp_path)

    # the same calls from this environment's SDK, on a second plant of the same service (the set
    # cover has several optimal answers here: CP-SAT's workers interleaved pick the same one)
    client.put_prior("sdk-here", tomato_case["prior"], label="03-05")
    reg = client.register("sdk-here", tomato_case["observation"])
    plan = client.plan("sdk-here", tc.ViewSpaceSpec.preset("hemisphere", n=32), registration_id=reg.id,
                       visited=["17", "4"], current_view="4", include_path=True,
                       config={"setcover": {"deterministic": True}})

    assert alone["same_on_read"] is True
    assert alone["views"] == plan.view_ids and plan.view_ids
    assert alone["order"] == plan.path.order == ["4", *plan.view_ids]
    # the same inputs on the same server: equal up to float formatting in JSON
    assert alone["coverage"] == pytest.approx(plan.predicted_coverage, abs=1e-12)
    assert alone["cost"] == pytest.approx(plan.path.total_cost, abs=1e-9)
    assert alone["chamfer_after"] == pytest.approx(reg.chamfer_after, abs=1e-12)
