"""A client generated from the checked-in OpenAPI document (openapi-python-client, with the
checked-in generator config) builds without dropping anything, imports, and runs one cycle
against a real server: prior, next-best view, register, plan (with its path), path, next prior."""

from __future__ import annotations

import base64
import importlib
import io
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tpvp.data.readers import encode_cloud

from service_testlib import ready, running_server

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "openapi" / "openapi.json"
CONFIG = ROOT / "openapi" / "openapi-python-client.yaml"
PACKAGE = "tpvp_generated_client"
#: What the generator prints when it leaves a schema, a body or a response out.
DROPPED = ("Unable to process", "Unsupported", "Cannot parse", "WARNING", "Warning(s)")


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """The generated package, imported from a temporary directory."""
    from ruamel.yaml import YAML

    out = tmp_path_factory.mktemp("generated")
    config = {**YAML(typ="safe").load(CONFIG), "post_hooks": []}  # no formatter needed to import it
    (out / "config.json").write_text(json.dumps(config))
    generator = Path(sys.executable).with_name("openapi-python-client")
    run = subprocess.run([str(generator), "generate", "--path", str(DOC), "--config", str(out / "config.json"),
                          "--meta", "none", "--output-path", str(out / PACKAGE)],
                         capture_output=True, text=True, timeout=300)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log
    assert not [word for word in DROPPED if word in log], log
    sys.path.insert(0, str(out))
    try:
        yield importlib.import_module(PACKAGE)
    finally:
        sys.path.remove(str(out))
        for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
            del sys.modules[name]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with running_server("sqlite", tmp_path_factory.mktemp("generated-client-server")) as server:
        ready(server)
        yield server


@pytest.fixture(scope="module")
def case():
    from tpvp_service.bench import _case

    pair, space, observation = _case("hemisphere")
    return pair.prior, observation


def test_every_generated_module_imports(generated):
    names = [m.name for m in pkgutil.walk_packages(generated.__path__, prefix=f"{PACKAGE}.")]
    for name in names:
        importlib.import_module(name)
    # every operation of the document has its module, every body and answer its model
    doc = json.loads(DOC.read_text())
    operations = {op["operationId"].replace("-", "_") for ops in doc["paths"].values() for op in ops.values()}
    modules = {name.rsplit(".", 1)[-1] for name in names if ".api." in name}
    assert operations <= modules, operations - modules
    for model in ("PlanCreateByRegistrationId", "RowPlanCreateByViewSpace", "RegistrationCreateByObservation",
                  "PriorCreateByPoints", "ConfigOverrides", "PointsPublic"):
        assert hasattr(generated.models, model), model


def test_one_cycle_through_the_generated_client(generated, live, case):
    from tpvp_generated_client.api.path import path_plan_path
    from tpvp_generated_client.api.plans import plans_next_best_view, plans_plan
    from tpvp_generated_client.api.plants import plants_download_version, plants_put_prior
    from tpvp_generated_client.api.registrations import registrations_register
    from tpvp_generated_client.types import File

    m = generated.models
    prior, observation = case
    client = generated.AuthenticatedClient(base_url=live.url, token=live.key_a, timeout=300)
    plant_id = "generated-client-plant"
    space = m.ViewSpaceCreateByPreset(preset=m.ViewSpaceCreateByPresetPreset.HEMISPHERE, n=32)
    visited = ["17", "8"]

    # the prior as a binary .npy body, and its download as .npy
    created = plants_put_prior.sync_detailed(plant_id, client=client, body=File(io.BytesIO(encode_cloud(prior, "npy"))))
    assert created.status_code == 201, created.content
    version = created.parsed
    assert isinstance(version, m.PriorVersionPublic) and version.version == 1
    download = plants_download_version.sync(plant_id, 1, client=client)
    np.testing.assert_array_equal(np.load(download.payload), prior)

    # the next-best view from the observation as base64 npy in JSON
    data = base64.b64encode(encode_cloud(observation, "npy")).decode()
    nbv = plans_next_best_view.sync(plant_id, client=client, body=m.NBVCreateByObservation(
        view_space=space, observation=m.CloudCreateByData(data=data, format_=m.CloudCreateByDataFormat.NPY),
        visited=visited))
    assert isinstance(nbv, m.NBVPublic) and nbv.view.id not in visited

    # register the observation (binary body), plan from the registration with its path
    registration = registrations_register.sync(plant_id, client=client,
                                               body=File(io.BytesIO(encode_cloud(observation, "npy"))))
    assert isinstance(registration, m.RegistrationPublic), registration
    assert registration.observation_points == len(observation)
    plan = plans_plan.sync(plant_id, client=client, body=m.PlanCreateByRegistrationId(
        registration_id=registration.id, view_space=space, visited=visited, include_path=True))
    assert isinstance(plan, m.PlanPublic), plan
    assert plan.registration_id == registration.id and plan.views
    assert plan.path.order == [visited[-1], *(v.id for v in plan.views)]

    # order the planned views again on their own
    path = path_plan_path.sync(client=client, body=m.PathCreate(views=[
        m.ViewCreate(id=v.id, position=v.position, orientation=v.orientation) for v in plan.views]))
    assert isinstance(path, m.PathPublic) and sorted(path.order) == sorted(v.id for v in plan.views)

    # the next cycle's prior as JSON points, replacing version 1 (If-Match)
    grown = (prior[::4] * 1.05).tolist()
    replaced = plants_put_prior.sync_detailed(plant_id, client=client, body=m.PriorCreateByPoints(points=grown),
                                              if_match=version.etag)
    assert replaced.status_code == 200, replaced.content
    assert replaced.parsed.version == 2 and replaced.parsed.point_count == len(grown)


def _raw_status(url: str, key: str, header: bytes) -> int:
    """The status of GET /v1/plants/p/prior with ``If-None-Match: <header>``, sent byte for byte."""
    import socket
    from urllib.parse import urlsplit

    where = urlsplit(url)
    with socket.create_connection((where.hostname, where.port), timeout=30) as conn:
        conn.sendall(b"GET /v1/plants/p/prior HTTP/1.1\r\nHost: test\r\nAuthorization: Bearer " + key.encode()
                     + b"\r\nIf-None-Match: " + header + b"\r\nConnection: close\r\n\r\n")
        answer = b""
        while chunk := conn.recv(65536):
            answer += chunk
    return int(answer.split(b" ", 2)[1])


def test_header_rule_of_the_document_is_the_servers(live):
    import re

    doc = json.loads(DOC.read_text())
    (parameter,) = [p for p in doc["paths"]["/v1/plants/{plant_id}/prior"]["get"]["parameters"]
                    if p["name"] == "If-None-Match"]
    (schema,) = [b for b in parameter["schema"]["anyOf"] if b["type"] == "string"]
    for byte in sorted(set(range(256)) - {0x0A, 0x0D}):  # CR and LF end a header
        value = b"a" + bytes([byte]) + b"b"
        allowed = re.fullmatch(schema["pattern"], value.decode("latin-1")) is not None
        status = _raw_status(live.url, live.key_a, value)
        assert status == (404 if allowed else 400), (hex(byte), status)  # 404: no plant p, the header taken
