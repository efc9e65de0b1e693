"""Write docs/integration.md: one whole cycle over plain HTTP and then with the SDK, run for real.

Starts `tpvp serve` on a free loopback port (SQLite in a temporary directory), runs each step's
code as it is printed in the page against it (a real tomato of the bundled sample, in
millimetres, sent in metres as binary PLY; the simulated scanner stands in for the robot's
camera), and writes the answers the service gave, shortened (long lists cut, numbers rounded).
Run: `make integration-guide` (about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

INTRO = """# Robot integration: one cycle, step by step

A robot controller's whole cycle with TPVP: store last cycle's model as the prior, scan the
initial view, ask for the next-best view, register, plan the remaining views with their path,
look at the plan, scan them, and store this cycle's model as the next prior. First over plain
HTTP (any language; here Python's `httpx`, each call is one `curl` away), then the same with
the Python SDK.

Everything below ran against a real service (`tpvp serve`, SQLite) on {date}; the answers are
the service's, shortened (lists cut after a few items, numbers rounded). The plant is the
bundled tomato (`tpvp/data/samples/tomato`, PLY files in millimetres): its scan of 03-08 is the
prior, 03-10 is the plant the robot scans now. The robot's camera is simulated
(`tpvp.sim.scanner`, [simulator.md](simulator.md)); a real robot sends what its camera saw
instead, or its depth images ([frames.md](frames.md)). Regenerate: `make integration-guide`.

Conventions: metres in the plant's world frame (z up); a view is an id and the camera's
*optical-frame* pose (z forward, x right, y down), quaternion **x, y, z, w**. Every body and
field: [api.md](api.md); errors and their codes: [service.md](service.md#error-codes).
"""

#: (title, text before the code, code run in one namespace, name of the value whose answer is shown)
HTTP_STEPS: list[tuple[str, str, str, str | None]] = [
    ("Setup", "The service's address and a key (`tpvp keys create --tenant greenhouse-a` prints one), "
     "the plant's two clouds in metres, the robot's view space (the hemisphere preset: 32 views at "
     "0.2 m around the plant) and its camera (an Intel RealSense D405, 7-50 cm); `capture` stands in "
     "for the robot moving there and scanning.", """
import base64
import httpx
import numpy as np
from tpvp.data.readers import encode_cloud, read_cloud
from tpvp.data.series import bundled_dir
from tpvp.sim.scanner import GroundTruth, Scanner
from tpvp.sim.camera import camera_from
from tpvp.viewspace import View, hemisphere

samples = bundled_dir() / "tomato"
prior_m = read_cloud(samples / "03-08.ply") / 1000.0     # the files are in millimetres
today_m = read_cloud(samples / "03-10.ply") / 1000.0
center = [round(float(c), 4) for c in today_m.mean(axis=0)]
view_space = {"preset": "hemisphere", "n": 32, "center": center, "radius": 0.2}
camera = "realsense_d405"
robot = Scanner(GroundTruth.from_points(today_m, voxel_size=0.0005), camera=camera_from(camera), table=True)

def capture(view: dict) -> np.ndarray:
    \"\"\"What the camera sees from a view of an answer (id, position, orientation x, y, z, w).\"\"\"
    return robot.capture(View(view["id"], view["position"], view["orientation"])).points

def as_npy(points: np.ndarray) -> dict:
    return {"data": base64.b64encode(encode_cloud(points, "npy")).decode(), "format": "npy"}

http = httpx.Client(base_url=BASE_URL, headers={"Authorization": f"Bearer {API_KEY}"}, timeout=300)
""", None),
    ("1. Store the prior", "Last cycle's model, binary PLY in metres, with `If-None-Match: *` so an existing "
     "plant is never overwritten by mistake. Keep the `ETag`: replacing the prior later needs it.", """
answer = http.put("/v1/plants/tomato-07/prior", content=encode_cloud(prior_m, "ply"),
                  headers={"Content-Type": "application/x-ply", "If-None-Match": "*"})
etag = answer.headers["ETag"]
""", "answer"),
    ("2. Scan the initial view, ask for the next-best view", "The robot scans its first view (`17` of the "
     "preset, near horizontal) and sends what it saw; the answer is the view that sees the most of the "
     "prior's surface not seen yet, with its pose.", """
first = hemisphere(32, radius=0.2, center=center).get("17")
seen = [capture({"id": "17", "position": first.position.tolist(), "orientation": first.orientation.tolist()})]
answer = http.post("/v1/plants/tomato-07/nbv", json={
    "view_space": view_space, "visited": ["17"], "observation": as_npy(np.vstack(seen)), "camera": camera})
nbv = answer.json()["view"]
""", "answer"),
    ("3. Scan it, register", "The prior is bent onto what the two views saw and inflated for growth. "
     "`confidence` and `low_confidence` say how far the aligned prior can be trusted; a low one means: "
     "scan more before planning, or plan with the `closed_loop` profile.", """
seen.append(capture(nbv))
observation = np.vstack(seen)
answer = http.post("/v1/plants/tomato-07/register", content=encode_cloud(observation, "npy"),
                   headers={"Content-Type": "application/x-npy"})
registration = answer.json()
""", "answer"),
    ("4. Plan the remaining views and their path", "The fewest views that see the rest of the plant (a set "
     "cover, `solver_status` `optimal` when proven), ordered into the shortest path from where the camera "
     "is. Each view carries its pose; the path its order, legs and length.", """
answer = http.post("/v1/plants/tomato-07/plan", json={
    "view_space": view_space, "visited": ["17", nbv["id"]], "current_view": nbv["id"],
    "registration_id": registration["id"], "include_path": True, "camera": camera})
plan = answer.json()
""", "answer"),
    ("5. Look at the plan", "The plan's 3D page (the plant, the approximation, the chosen views and the "
     "path) opens in a browser from the answer's `page_url`: a signed link, valid for an hour, that "
     "needs no key (revoking the key that asked for it ends it).", """
page = httpx.get(plan["page_url"])              # no Authorization header: what a browser does
""", "page"),
    ("6. Scan the planned views, store the next prior", "The robot follows the path and scans; what it saw "
     "becomes the next cycle's prior. `If-Match` with the ETag of step 1: if another controller replaced "
     "the prior meanwhile, this is a 412 and nothing is overwritten.", """
for view in plan["views"]:
    seen.append(capture(view))
answer = http.put("/v1/plants/tomato-07/prior?label=03-10", content=encode_cloud(np.vstack(seen), "npy"),
                  headers={"Content-Type": "application/x-npy", "If-Match": etag})
""", "answer"),
    ("How much of the plant the cycle saw", "Only the simulator knows the true plant: the share of the "
     "surface some view of the space can see that the cycle's views saw ([simulator.md](simulator.md)).", """
from tpvp.metrics import views_coverage
space = hemisphere(32, radius=0.2, center=center)
scanned = ["17", nbv["id"], *(v["id"] for v in plan["views"])]
coverage = {"views": len(scanned), "coverage": views_coverage(space.indices(scanned), robot.visibility(space))}
""", "coverage"),
]

SDK_STEPS: list[tuple[str, str, str, str | None]] = [
    ("The whole cycle", "`pip install ./clients` (the SDK alone needs numpy and httpx). The same calls as "
     "above, typed: answers are pydantic models, errors are exceptions named by their code "
     "(`tpvp_client.errors`), retries and idempotency keys are handled. `Client.in_process()` runs the "
     "same calls without a server.", """
from tpvp_client import Client

with Client(BASE_URL, API_KEY) as client:
    client.put_prior("tomato-08", prior_m, create_only=True)
    seen = [capture({"id": "17", "position": first.position.tolist(), "orientation": first.orientation.tolist()})]
    nbv = client.nbv("tomato-08", np.vstack(seen), view_space, visited=["17"], camera=camera)
    seen.append(capture(nbv.view.model_dump()))
    registration = client.register("tomato-08", np.vstack(seen))
    plan = client.plan("tomato-08", view_space, visited=["17", nbv.view.id], current_view=nbv.view.id,
                       registration_id=registration.id, include_path=True, camera=camera)
    for view in plan.views:
        seen.append(capture(view.model_dump()))
    prior = client.put_prior("tomato-08", np.vstack(seen), label="03-10", if_match=client.get_prior("tomato-08").etag)
""", "plan"),
]


def shorten(value: Any, *, items: int = 4, digits: int = 4) -> Any:
    """A JSON value fit to read: lists and objects cut after ``items`` (with a count), floats
    rounded."""
    if isinstance(value, float):
        return float(f"{value:.{digits}g}")
    if isinstance(value, str) and "?token=" in value:
        return value.split("?token=")[0] + "?token=..."  # a signed page link
    if isinstance(value, list):
        head = [shorten(v, items=items, digits=digits) for v in value[:items]]
        return head + ([f"... {len(value) - items} more"] if len(value) > items else [])
    if isinstance(value, dict):
        keep = list(value.items())[: max(items, 24)] if len(value) <= 24 else list(value.items())[:items]
        out = {k: shorten(v, items=items, digits=digits) for k, v in keep}
        if len(keep) < len(value):
            out["..."] = f"{len(value) - len(keep)} more"
        return out
    return value


def describe(answer: Any) -> str:
    """An HTTP answer (status, ETag, JSON) or an SDK model, as the page shows it."""
    import httpx

    if isinstance(answer, httpx.Response):
        head = f"HTTP {answer.status_code}"
        if "etag" in answer.headers:
            head += f"  ETag: {answer.headers['etag']}"
        kind = answer.headers.get("content-type", "")
        if not kind.startswith("application/json"):
            return head + f"  Content-Type: {kind}  ({len(answer.content) / 1e6:.2f} MB)"
        body = answer.json() if answer.headers.get("content-type", "").startswith("application/json") else None
        return head + ("\n" + json.dumps(shorten(body), indent=2) if body is not None else "")
    dump = getattr(answer, "model_dump", None)
    data = dump(mode="json") if dump else answer
    return json.dumps(shorten(data), indent=2, default=str)


def run_steps(steps, namespace: dict) -> list[str]:
    parts = []
    for title, text, code, shown in steps:
        code = textwrap.dedent(code).strip("\n")
        t0 = time.perf_counter()
        exec(compile(code, f"<{title}>", "exec"), namespace)  # the page's own code, run as printed
        print(f"  {title}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        parts += [f"### {title}", "", text, "", "```python", code, "```", ""]
        if shown is not None:
            parts += ["```text", describe(namespace[shown]), "```", ""]
    return parts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=ROOT / "docs" / "integration.md")
    args = parser.parse_args(argv)
    from tpvp_scanner.server import ServiceProcess

    with tempfile.TemporaryDirectory(prefix="tpvp-guide-") as tmp:
        with ServiceProcess(Path(tmp), tenant="greenhouse-a") as service:
            namespace: dict[str, Any] = {"BASE_URL": service.base_url, "API_KEY": service.api_key}
            parts = [INTRO.format(date=time.strftime("%Y-%m-%d")), "## Over plain HTTP", ""]
            parts += run_steps(HTTP_STEPS, namespace)
            parts += ["## The same with the SDK", ""]
            parts += run_steps(SDK_STEPS, {**namespace})
    args.output.write_text("\n".join(parts).rstrip() + "\n")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
