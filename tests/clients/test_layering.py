"""The SDK needs neither the server's code nor FastAPI; importing it loads none of the heavy stack."""

import subprocess
import sys

CODE = """
import sys
import numpy as np
import tpvp_client
client = tpvp_client.Client.in_process()
client.put_prior("p", np.random.default_rng(0).uniform(-0.05, 0.05, (100, 3)))
client.path([tpvp_client.ViewPose(id=str(i), position=[i, 0, 1], orientation=[0, 0, 0, 1]) for i in range(3)])
import tpvp_scanner.simulate, tpvp_scanner.cli
bad = sorted(m for m in sys.modules if m.split(".")[0] in ("fastapi", "starlette", "tpvp_service", "uvicorn", "sqlalchemy"))
print(",".join(bad))
"""


def test_sdk_imports_no_server_code():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_public_names():
    import tpvp_client

    for name in tpvp_client.__all__:
        assert hasattr(tpvp_client, name), name
    assert issubclass(tpvp_client.APITimeoutError, tpvp_client.APIConnectionError)
    assert issubclass(tpvp_client.NotFoundError, tpvp_client.APIStatusError)
    assert issubclass(tpvp_client.APIStatusError, tpvp_client.APIError)


def test_importing_the_sdk_loads_no_heavy_module():
    code = ("import sys, tpvp_client, tpvp_client.files, tpvp_client.local\n"
            "heavy = ('torch', 'open3d', 'fastapi', 'sqlalchemy', 'scipy', 'tpvp', 'tpvp_service', 'tpvp_scanner')\n"
            "print(','.join(sorted({m.split('.')[0] for m in sys.modules} & set(heavy))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""
