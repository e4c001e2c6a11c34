"""Does the console's live view keep up with a map at ``--pace 20`` while 50 clients poll?

Starts ``drivebench serve --bench sim --bench sim --pace P`` on a fresh SQLite file (as
``api_load.py`` does), then runs the shipped efficiency map on sim-1 twice:

1. no load: the console's run page open in headless chromium, and a reader of the same stream
   the console reads (``GET /runs/{id}/stream``, bearer token, in this process);
2. loaded: the same, while ``--clients`` clients each poll ``GET /runs/{id}`` and
   ``GET /runs/{id}/points`` every ``--interval`` s (``api_load.client``) until the run ends.

The lag of a point is from its commit (``created_at``, stamped by the worker just before it
commits: the lag includes the commit itself) to its arrival: in the browser, when the console's
stream reader hands it to the page (``window.drivebench.points``; the plot is redrawn at the
next animation frame, <= 17 ms later), and in the stream reader here. Points committed before
the page or the reader were following are left out. Goal: every lag <= 1 s. Usage::

    .venv/bin/python benchmarks/console_load.py [--clients 50] [--interval 1] [--pace 20]
        [--no-browser]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from api_load import client, create_token, percentile, start_server

TERMINAL = {"completed", "failed", "aborted"}
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")


def epoch(iso: str) -> float:
    return datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp()


def open_console(base: str, token: str) -> Any:
    """Headless chromium signed in to the console (the token in this tab's session storage)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--no-first-run",
        "--disable-dev-shm-usage",
        "--window-size=1920,1080",
    ):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    driver.get(f"{base}/")
    WebDriverWait(driver, 60).until(lambda d: d.find_element(By.ID, "token").is_displayed())
    driver.find_element(By.ID, "token").send_keys(token)
    driver.find_element(By.ID, "login-submit").click()
    WebDriverWait(driver, 60).until(lambda d: d.find_element(By.ID, "who").text.strip())
    return driver


def read_stream(base: str, token: str, run_id: int, out: list[tuple[int, float, float]]) -> None:
    """(index, committed, arrived) of every point the stream sends, until the run ends."""
    headers = {"Authorization": f"Bearer {token}"}
    with (
        httpx.Client(base_url=base, headers=headers, timeout=None) as http,
        http.stream("GET", f"/runs/{run_id}/stream") as response,
    ):
        kind = None
        for line in response.iter_lines():
            if line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: ") and kind == "point":
                p = json.loads(line[6:])
                out.append((int(p["index"]), epoch(p["created_at"]), time.time()))


def poll_load(
    base: str, token: str, run_id: int, clients: int, interval_s: float, done: threading.Event
) -> tuple[int, list[str]]:
    """``clients`` pollers of the run until ``done``; (requests answered, errors)."""

    async def main() -> tuple[int, list[str]]:
        stop, start = asyncio.Event(), asyncio.Event()
        latencies: list[float] = []
        errors: list[str] = []
        headers = {"Authorization": f"Bearer {token}"}
        https = [
            httpx.AsyncClient(base_url=base, headers=headers, timeout=10) for _ in range(clients)
        ]
        ready = [asyncio.Event() for _ in https]
        tasks = [
            asyncio.create_task(
                client(
                    h,
                    [run_id],
                    interval_s,
                    i * interval_s / clients,
                    r,
                    start,
                    stop,
                    latencies,
                    errors,
                )
            )
            for i, (h, r) in enumerate(zip(https, ready, strict=True))
        ]
        for r in ready:
            await r.wait()
        start.set()
        while not done.is_set():
            await asyncio.sleep(0.05)
        stop.set()
        await asyncio.gather(*tasks)
        return len(latencies), errors

    return asyncio.run(main())


def one_map(base: str, token: str, driver: Any, clients: int, interval_s: float) -> dict[str, Any]:
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=base, headers=headers, timeout=30) as http:
        done = threading.Event()
        load: list[tuple[int, list[str]]] = []
        r = http.post("/runs", json={"bench": "sim-1", "library": "efficiency_map"})
        r.raise_for_status()
        run_id = int(r.json()["id"])
        loader = None
        if clients:
            loader = threading.Thread(
                target=lambda: load.append(
                    poll_load(base, token, run_id, clients, interval_s, done)
                ),
                daemon=True,
            )
            loader.start()
        stream: list[tuple[int, float, float]] = []
        reader = threading.Thread(
            target=read_stream, args=(base, token, run_id, stream), daemon=True
        )
        reader.start()
        stream_from = time.time()
        page_from = math.inf
        if driver is not None:
            driver.execute_script("location.hash = arguments[0]", f"#/runs/{run_id}")
            while not driver.execute_script("return !!document.querySelector('#run-head .badge')"):
                time.sleep(0.05)
            page_from = time.time()
        while http.get(f"/runs/{run_id}").json()["state"] not in TERMINAL:
            time.sleep(0.2)
        reader.join(30)
        done.set()
        if loader is not None:
            loader.join(60)
        total = len(http.get(f"/runs/{run_id}/points").json())
    seen: list[dict[str, Any]] = []
    if driver is not None:
        seen = driver.execute_script(
            "return window.drivebench.points.filter(p => p.run === arguments[0])", run_id
        )
    stream_lags = [a - c for _, c, a in stream if c >= stream_from]
    page_lags = [epoch(p["seen"]) - epoch(p["committed"]) for p in seen]
    page_lags = [
        lag for p, lag in zip(seen, page_lags, strict=True) if epoch(p["committed"]) >= page_from
    ]
    return {
        "run": run_id,
        "points": total,
        "stream": stream_lags,
        "stream_all": len(stream),
        "page": page_lags,
        "page_all": len(seen),
        "requests": load[0][0] if load else 0,
        "errors": load[0][1] if load else [],
    }


def summary(lags: list[float]) -> str:
    if not lags:
        return "no points measured"
    ms = [x * 1000 for x in lags]
    return (
        f"n {len(ms):3d}  p50 {percentile(ms, 50):6.0f}  p95 {percentile(ms, 95):6.0f}  "
        f"max {max(ms):6.0f} ms"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--interval", type=float, default=1.0, help="s between a client's polls")
    parser.add_argument("--pace", type=float, default=20.0)
    parser.add_argument("--no-browser", action="store_true", help="measure the stream only")
    args = parser.parse_args()
    use_browser = not args.no_browser and CHROMIUM.exists() and CHROMEDRIVER.exists()

    with tempfile.TemporaryDirectory(prefix="drivebench-console-") as tmp:
        workdir = Path(tmp)
        url = f"sqlite:///{workdir / 'console.db'}"
        token = create_token(workdir, url)
        proc, base = start_server(workdir, url, args.pace)
        driver = open_console(base, token) if use_browser else None
        try:
            quiet = one_map(base, token, driver, 0, args.interval)
            loaded = one_map(base, token, driver, args.clients, args.interval)
        finally:
            if driver is not None:
                driver.quit()
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)

    print(
        f"service: drivebench serve, 2 simulated benches, the shipped map on sim-1 at pace "
        f"{args.pace:g}, SQLite; {os.cpu_count()} CPUs shared with the browser and the clients"
    )
    print(
        f"load: {args.clients} clients, each GET /runs/{{id}} + /points every {args.interval:g} s; "
        f"{loaded['requests']} requests answered, {len(loaded['errors'])} errors"
    )
    print("lag from a point's commit to its arrival       no polling load          "
          f"{args.clients} polling clients")  # fmt: skip
    print(f"  stream reader (as the console reads it)  {summary(quiet['stream'])}  |  "
          f"{summary(loaded['stream'])}")  # fmt: skip
    if use_browser:
        print(f"  console page in chromium                 {summary(quiet['page'])}  |  "
              f"{summary(loaded['page'])}")  # fmt: skip
    worst = max(
        quiet["stream"] + loaded["stream"] + quiet["page"] + loaded["page"], default=math.inf
    )
    complete = all(
        r["stream_all"] == r["points"] and (not use_browser or r["page_all"] == r["points"])
        for r in (quiet, loaded)
    )
    print(
        f"every point reached the {'page and the ' if use_browser else ''}reader: "
        f"{'yes' if complete else 'NO'} ({quiet['points']} + {loaded['points']} points)"
    )
    print(f"goal (every lag <= 1 s): {'met' if worst <= 1.0 and complete else 'NOT met'} "
          f"(worst {worst * 1000:.0f} ms)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
