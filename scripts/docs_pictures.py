"""Regenerate the pictures of the README and docs/ (``make pictures``).

1. ``tpvp bench --plots`` (the whole planning benchmark; ``--limit N`` its first N cases per view
   space, ``--quick`` the quick one): the charts and the 3D plan page of the first case of each
   view space;
2. ``tpvp simulate --in-process --report`` on the bundled tomato: the season chart;
3. the hemisphere's plan page opened in Debian's chromium (Playwright) and screenshotted, once as
   it opens and once with the prior and the views hidden by clicks on their legend entries (the
   plot then zooms to the plant: warped prior, growth points, observation).
4. ``--service``: a real ``tpvp serve`` (SQLite, temporary) given a prior, a registration and a
   plan of the bundled maize pair by the SDK; prints the sizes of its two pages and the time of
   three GETs each (``--service-only``: this step alone).

Writes docs/pictures/*.png and the charts' data (*.json).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "pictures"
CHARTS = ("coverage_vs_views", "methods", "stage_seconds")
HIDDEN_IN_CLOSEUP = ("prior P (previous cycle)", "candidate views", "robot route", "initial + next-best views",
                     "planned views (path order)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the quick benchmark (2 cases per view space)")
    parser.add_argument("--limit", type=int, default=None, metavar="N",
                        help="only the first N cases per view space (default: all 36)")
    parser.add_argument("--chromium", default="/usr/bin/chromium", help="the browser (default Debian's)")
    parser.add_argument("--service", action="store_true", help="also time the service's pages")
    parser.add_argument("--service-only", action="store_true", help="only time the service's pages")
    args = parser.parse_args()
    if args.service or args.service_only:
        _service_pages()
    if args.service_only:
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="tpvp-pictures-") as tmp:
        tmp = Path(tmp)
        bench = [sys.executable, "-m", "tpvp.cli", "bench", "--quiet", "--json", str(tmp / "bench.json"),
                 "--plots", str(tmp / "plots"), *(["--quick"] if args.quick else []),
                 *(["--limit", str(args.limit)] if args.limit else [])]
        _run(bench)
        for stem in CHARTS:
            for ext in ("png", "json"):
                shutil.copy(tmp / "plots" / f"{stem}.{ext}", OUT / f"{stem}.{ext}")
        page = tmp / "plots" / "plan_hemisphere.html"
        print(f"plan page: {page.stat().st_size:,} bytes")
        _run([sys.executable, "-m", "tpvp.cli", "simulate", "--in-process", "--quiet", "--report", str(tmp / "season")])
        shutil.copy(tmp / "season" / "season.png", OUT / "season.png")
        _screenshots(page, args.chromium)
    for p in sorted(OUT.iterdir()):
        print(f"wrote {p.relative_to(ROOT)} ({p.stat().st_size:,} bytes)")
    return 0


def _service_pages() -> None:
    import statistics

    import httpx

    import tpvp_client as tc
    from tpvp_scanner.server import ServiceProcess
    from tpvp_service.bench import _case

    pair, _, observation = _case("hemisphere")
    with tempfile.TemporaryDirectory(prefix="tpvp-pictures-service-") as tmp:
        service = ServiceProcess(Path(tmp), tenant="pictures")
        service.start()
        with service, tc.Client(service.base_url, api_key=service.api_key, timeout=300) as client:
            client.put_prior("maize", pair.prior)
            reg = client.register("maize", observation)
            plan = client.plan("maize", tc.ViewSpaceSpec.preset("hemisphere"), registration_id=reg.id,
                               visited=["17", "8"], include_path=True)
            for what, ids in (("plan", {"plan_id": plan.id}), ("registration", {"registration_id": reg.id})):
                url = client.page_url("maize", **ids)  # a signed link: no key header
                times, size = [], 0
                for _ in range(3):
                    t0 = time.perf_counter()
                    r = httpx.get(url, timeout=120)
                    times.append(time.perf_counter() - t0)
                    r.raise_for_status()
                    size = len(r.content)
                inline = httpx.get(url + "&plotly=inline", timeout=120)
                inline.raise_for_status()
                print(f"service {what} page: {size:,} bytes ({len(inline.content):,} with plotly=inline), GET "
                      f"{statistics.median(times):.2f} s median of 3 ({', '.join(f'{x:.2f}' for x in times)})")


def _run(cmd: list[str]) -> None:
    print("$ tpvp", " ".join(cmd[3:]), flush=True)
    out = subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.PIPE, text=True).stdout
    for line in out.splitlines():
        if ".html" in line or "report:" in line:
            print(line)


def _screenshots(page: Path, chromium: str) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=["--enable-unsafe-swiftshader",
                                                                      "--use-angle=swiftshader"])
        try:
            tab = browser.new_page(viewport={"width": 1400, "height": 860})
            t0 = time.perf_counter()
            tab.goto(page.as_uri())
            tab.wait_for_function("() => { const g = document.getElementById('tpvp-plot');"
                                  " return !!(g && g._fullLayout && g.querySelector('canvas')); }", timeout=120_000)
            print(f"plan page drawn in chromium (SwiftShader) in {time.perf_counter() - t0:.1f} s")
            tab.wait_for_timeout(1000)
            tab.screenshot(path=str(OUT / "viewer_plan.png"))
            # the plant alone: the prior and the views hidden by clicks on their legend entries
            for name in HIDDEN_IN_CLOSEUP:  # one click each, apart: two within 300 ms are a double click
                tab.locator(".legend .traces", has_text=name).locator(".legendtoggle").click()
                tab.mouse.move(1, 1)
                tab.wait_for_timeout(1000)
            tab.mouse.move(1, 1)
            tab.wait_for_timeout(1500)
            tab.screenshot(path=str(OUT / "viewer_plan_closeup.png"))
        finally:
            browser.close()


if __name__ == "__main__":
    sys.exit(main())
