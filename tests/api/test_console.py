"""The operator console in a real browser (Debian's headless chromium through its chromedriver)
against a real ``drivebench serve --pace 10`` process: sign in, preview and start the shipped map,
watch its points arrive on the map, pause and resume, open a point's evidence, press STOP and see
the bench at rest; a viewer sees no buttons; the page fits a tablet; a temperature rise (``--pace
500``) shows its gradient, predicted final temperature and ETA while it holds.

Outside network access is blocked as in ``test_browser.py`` and every resource the page loaded
must come from the service. Screenshots of each page go to ``$DRIVEBENCH_ARTIFACTS/console`` (or
the test's tmp dir); with ``DRIVEBENCH_CONSOLE_FIGURES=docs/figures`` they are also written as
``console-*.png`` there (``FIGURES``: how the figures in ``docs/console.md`` were made).
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.api.test_browser import CHROMEDRIVER, offline_chromium_options
from tests.api.test_serve import Server, drivebench

pytestmark = pytest.mark.browser

WAIT_S = 60
DESKTOP = (1920, 1080)
TABLET = (1024, 1366)  # a 12.9" tablet, portrait
ENDED = {"completed", "failed", "aborted", "interrupted"}
#: the screenshots docs/console.md shows (one per page and state worth seeing)
FIGURES = {
    "benches",
    "runs-clipped",
    "run",
    "evidence",
    "benches-stopped",
    "runs-tablet",
    "run-thermal",
}
#: a map with two points beyond the simulated bench's 52 N m
CLIPPED_YAML = """\
name: too-much-torque
version: 1
steps:
  - type: efficiency_map
    speeds_rpm: [500, 1000]
    torques_nm: [10, 200]
"""


def serve(tmp_path: Path, pace: float) -> Iterator[tuple[str, dict[str, str]]]:
    """(base URL, {role: token}) of ``drivebench serve --pace <pace>`` on a fresh SQLite file."""
    url = f"sqlite:///{tmp_path / 'console.db'}"
    tokens = {}
    for role in ("operator", "viewer"):
        done = drivebench(
            "token", "create", "--role", role, "--name", f"{role}-1", "--database-url", url,
            cwd=tmp_path,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        tokens[role] = done.stdout.strip()
    server = Server(tmp_path, "--database-url", url, "--pace", f"{pace:g}")
    try:
        server.wait_ready()
        yield server.url, tokens
    finally:
        server.stop()


@pytest.fixture
def service(tmp_path: Path) -> Iterator[tuple[str, dict[str, str]]]:
    """The service at ``--pace 10``: the shipped map in minutes."""
    yield from serve(tmp_path, 10)


@pytest.fixture
def fast_service(tmp_path: Path) -> Iterator[tuple[str, dict[str, str]]]:
    """The service at ``--pace 500``: the shipped temperature rise's 2.5 h hold in about 20 s."""
    yield from serve(tmp_path, 500)


@pytest.fixture
def shots(tmp_path: Path) -> Callable[[Any, str], None]:
    """``shot(driver, name)``: a screenshot of the page as it is, into the artifact dir."""
    out = Path(os.environ.get("DRIVEBENCH_ARTIFACTS", tmp_path)) / "console"
    out.mkdir(parents=True, exist_ok=True)
    figures = os.environ.get("DRIVEBENCH_CONSOLE_FIGURES")

    def shot(driver: Any, name: str) -> None:
        assert driver.save_screenshot(str(out / f"console-{name}.png"))
        if figures and name in FIGURES:
            Path(figures).mkdir(parents=True, exist_ok=True)
            assert driver.save_screenshot(str(Path(figures) / f"console-{name}.png"))

    return shot


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = offline_chromium_options(tmp_path / "chromium-profile", DESKTOP)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        yield driver
    finally:
        driver.quit()


class Console:
    """The console page in ``driver``, with waits that say what they waited for."""

    def __init__(self, driver: Any, base: str) -> None:
        from selenium.common.exceptions import StaleElementReferenceException
        from selenium.webdriver.support.ui import WebDriverWait

        self.d = driver
        self.base = base
        # the live page redraws its parts: an element found may be replaced a moment later
        self.wait = WebDriverWait(
            driver,
            WAIT_S,
            poll_frequency=0.1,
            ignored_exceptions=(StaleElementReferenceException,),
        )

    def until(self, what: str, condition: Callable[[], Any]) -> Any:
        return self.wait.until(lambda _d: condition(), message=f"waited for: {what}")

    def css(self, selector: str) -> Any:
        from selenium.webdriver.common.by import By

        return self.d.find_element(By.CSS_SELECTOR, selector)

    def all(self, selector: str) -> list[Any]:
        from selenium.webdriver.common.by import By

        return list(self.d.find_elements(By.CSS_SELECTOR, selector))

    def js(self, script: str, *args: Any) -> Any:
        return self.d.execute_script(script, *args)

    def sign_in(self, token: str) -> None:
        self.d.get(f"{self.base}/")
        field = self.until("the sign-in dialog", lambda: self._visible("#token"))
        field.send_keys(token)
        self.css("#login-submit").click()
        self.until("the signed-in name", lambda: self.css("#who").text.strip())

    def _visible(self, selector: str) -> Any:
        found = self.all(selector)
        return found[0] if found and found[0].is_displayed() else None

    def click(self, what: str, selector: str) -> None:
        """Click ``selector`` once it is there, found and clicked in one step (the live parts
        of the page are redrawn under a finder's feet)."""
        script = "const e = document.querySelector(arguments[0]); if (e) e.click(); return !!e"
        self.until(what, lambda: self.js(script, selector))

    def go(self, hash_: str) -> None:
        self.js("location.hash = arguments[0]", hash_)

    def attr(self, selector: str, name: str) -> str | None:
        value: str | None = self.js(
            "const e = document.querySelector(arguments[0]);"
            " return e && e.getAttribute(arguments[1])",
            selector,
            name,
        )
        return value

    def map_points(self) -> int:
        return int(self.attr("#map-plot", "data-points") or 0)

    def run_state(self) -> str | None:
        return self.attr("#run-head .badge", "data-state")

    def requests(self) -> list[dict[str, Any]]:
        found: list[dict[str, Any]] = self.js("return window.drivebench.requests")
        return found


def test_operator_starts_watches_pauses_and_stops_the_shipped_map(
    service: tuple[str, dict[str, str]],
    browser: Any,
    shots: Callable[[Any, str], None],
    tmp_path: Path,
) -> None:
    base, tokens = service
    ui = Console(browser, base)
    api = httpx.Client(
        base_url=base, headers={"Authorization": f"Bearer {tokens['operator']}"}, timeout=30
    )

    # the page is served with a policy that keeps every request on this host
    page = httpx.get(f"{base}/", timeout=30)
    assert page.status_code == 200
    assert "default-src 'self'" in page.headers["content-security-policy"]

    ui.sign_in(tokens["operator"])
    assert "operator-1" in ui.css("#who").text
    card = ui.until("the sim-1 card", lambda: ui._visible('[data-bench="sim-1"]'))
    ui.until("sim-1 idle", lambda: ui.attr('[data-bench="sim-1"] .badge', "data-state") == "idle")
    assert "2000 rpm" in card.text and "52 N m" in card.text  # the ratings
    assert "owner" in card.text and "heartbeat" in card.text
    shots(browser, "benches")

    # an uploaded file with clipped points: the preview names them, Start waits for a tick
    ui.go("#/runs")
    clipped = tmp_path / "too-much-torque.yaml"
    clipped.write_text(CLIPPED_YAML)
    ui.until("the start form", lambda: ui._visible("#start-file")).send_keys(str(clipped))
    ui.css("#preview-button").click()
    ui.until("the clipped preview", lambda: ui.attr("#preview .preview", "data-clipped") == "2")
    assert "ratings.max_torque_nm" in ui.css("#preview").text
    start = ui.css("#start-run")
    assert not start.is_enabled()
    # Start without the tick (the button forced on, as on a page older than the bench's
    # ratings): the API refuses the clipped points and the page says which and why
    ui.js("document.querySelector('#start-run').disabled = false")
    start.click()
    refused = ui.until(
        "the clipped refusal",
        lambda: "start refused (422)" in ui.css("#notice").text and ui.css("#notice").text,
    )
    assert "2 point(s) lie outside sim-1's ratings" in refused and "200 N m" in refused
    assert api.get("/runs").json()["total"] == 0  # nothing was queued
    ui.until("the clipped preview again", lambda: ui._visible("#accept-clipped"))
    start = ui.css("#start-run")
    assert not start.is_enabled()
    ui.css("#accept-clipped").click()
    assert start.is_enabled()
    ui.js("document.getElementById('notice').hidden = true")  # the figure: the preview alone
    shots(browser, "runs-clipped")

    # the shipped map from the library: 105 points and its bench time, then started
    ui.js(
        "const f = document.querySelector('#start-file');"
        " f.value = ''; f.dispatchEvent(new Event('change'))"
    )
    ui.css("#preview-button").click()
    ui.until("the map's preview", lambda: ui.attr("#preview .preview", "data-points") == "105")
    assert ui.attr("#preview .preview", "data-clipped") == "0"
    assert re.search(r"\d+:\d\d:\d\d estimated", ui.css("#preview-time").text)
    shots(browser, "runs")
    ui.css("#start-run").click()
    ui.until("the run page", lambda: ui.js("return location.hash").startswith("#/runs/1"))

    # points arrive on the map while it runs
    ui.until("the run running", lambda: ui.run_state() == "running")
    ui.until("a first point on the map", lambda: ui.map_points() >= 1)
    first = ui.map_points()
    ui.until("more points on the map", lambda: ui.map_points() >= first + 3)

    # pause: the run pauses at the next point and no point arrives while it is paused
    ui.click("the pause button", '#run-head [data-action="pause"]')
    ui.until("the run paused", lambda: ui.run_state() == "paused")
    assert api.get("/runs/1").json()["state"] == "paused"
    held = len(api.get("/runs/1/points").json())
    # every point committed before the pause is on the map (drawn at the next frame)
    ui.until("every committed point on the map", lambda: ui.map_points() == held)
    shots(browser, "run-paused")
    assert len(api.get("/runs/1/points").json()) == held  # nothing measured while paused
    ui.click("the resume button", '#run-head [data-action="resume"]')
    ui.until("the run running again", lambda: ui.run_state() == "running")
    ui.until("points arriving again", lambda: ui.map_points() > held)

    # enough neighbouring grid points: iso-efficiency lines on the map
    ui.until("iso-efficiency lines", lambda: int(ui.attr("#map-plot", "data-isolines") or 0) > 0)
    shots(browser, "run")

    # a point's evidence: its steady window, the criterion that passed
    ui.until("point 3 in the table", lambda: ui.all('#points tr[data-index="3"]'))
    ui.css('#points tr[data-index="3"]').click()
    evidence = ui.until("the evidence of point 3", lambda: ui._visible('#evidence[data-point="3"]'))
    assert "speed_rpm" in evidence.text and "passed" in evidence.text
    assert ui.all('#evidence svg[data-channel="speed_rpm"] path')
    ui.js("document.getElementById('evidence').scrollIntoView()")
    shots(browser, "evidence")
    ui.js("window.scrollTo(0, 0)")

    # STOP on the benches page: the answer says which run it aborts; the bench comes to rest,
    # the run ends aborted by the bench stop and the card shows the safe stop with its sample
    ui.go("#/benches")
    stop = ui.until("the STOP button", lambda: ui._visible('[data-stop="sim-1"]'))
    assert api.get("/runs/1").json()["state"] == "running"
    stop.click()
    sent = ui.until(
        "the bench stop request",
        lambda: [
            r
            for r in ui.requests()
            if r["method"] == "POST" and r["path"] == "/benches/sim-1/stop" and r["status"]
        ],
    )
    assert sent[0]["status"] == 202, sent
    outcome = ui.until(
        "the stop's outcome",
        lambda: (
            "stop recorded for bench sim-1" in ui.css("#notice").text and ui.css("#notice").text
        ),
    )
    assert "aborts run 1" in outcome
    assert ui.attr('[data-bench="sim-1"] [data-stop-outcome]', "data-aborted") == "1"
    assert not any(r["path"] == "/runs/1/abort" for r in ui.requests())
    ui.until("run 1 ended", lambda: api.get("/runs/1").json()["state"] in ENDED)
    ended = api.get("/runs/1").json()
    assert ended["state"] == "aborted" and ended["reason"].startswith("bench stop by operator-1")
    ui.until(
        "the bench at rest",
        lambda: ui.attr('[data-bench="sim-1"] .badge', "data-state") in ("idle", "stopped"),
    )
    bench = ui.until(
        "the stop recorded",
        lambda: (
            (b := api.get("/benches/sim-1").json())["last_stop"]
            and not b["stop_request"]["pending"]
            and b
        ),
    )
    assert bench["state"] in ("idle", "stopped")
    assert bench["last_stop"]["reason"].startswith("bench stop by operator-1")
    assert abs(bench["last_stop"]["sample"]["speed_rpm"]) < 5.0
    assert abs(bench["last_stop"]["sample"]["torque_nm"]) < 0.5
    # the card: the last safe stop (this one) with the sample after it, at rest
    last = '[data-bench="sim-1"] [data-last-stop]'
    # (the aborted run's end is a safe stop too, recorded before the bench stop's: wait for both)
    ui.until(
        "the last safe stop on the card, the request no longer pending",
        lambda: (
            any("bench stop by operator-1" in e.text for e in ui.all(last))
            and not ui.all('[data-bench="sim-1"] [data-stop-pending]')
        ),
    )
    assert abs(float(ui.attr(last, "data-speed") or "nan")) < 5.0
    assert abs(float(ui.attr(last, "data-torque") or "nan")) < 0.5
    assert "rpm" in ui.css(last).text and "N m" in ui.css(last).text
    rest = ui.until(
        "the last sample", lambda: ui._visible('[data-bench="sim-1"] [data-channel="speed_rpm"]')
    )
    assert rest.text.strip()
    shots(browser, "benches-stopped")
    ui.go("#/runs/1")
    ui.until("the run page says it ended", lambda: ui.run_state() in ENDED)
    assert ui.run_state() == "aborted" and "bench stop by operator-1" in ui.css("#run-head").text
    ui.until(
        "the export downloads", lambda: ui.all('#downloads [data-download="efficiency-map.csv"]')
    )

    # every request of the page went to this service, and the page holds no external URL
    resources = ui.js("return performance.getEntriesByType('resource').map(e => e.name)")
    assert resources and all(r.startswith(f"{base}/") for r in resources), resources
    static = Path(__file__).parents[2] / "service" / "api" / "console" / "static"
    ours = sorted(p.name for p in static.iterdir() if p.is_file() and p.suffix != ".html")
    assert "console.js" in ours and "run.js" in ours
    for path in ["/", *(f"/console-static/{name}" for name in ours)]:
        text = httpx.get(f"{base}{path}", timeout=30).text
        urls = set(re.findall(r"https?://[^\s\"'`)]+", text)) - {"http://www.w3.org/2000/svg"}
        assert not urls, (path, urls)
    severe = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    # the one failed request: the start of the clipped points without the tick (422)
    assert not [e for e in severe if not re.search(r"/runs - .* status of 422", e["message"])], (
        severe
    )

    # the clipped file, confirmed: it runs its two points within the ratings
    ui.go("#/runs")
    ui.until("the start form", lambda: ui._visible("#start-file")).send_keys(str(clipped))
    ui.css("#preview-button").click()
    ui.until("the clipped preview", lambda: ui.attr("#preview .preview", "data-clipped") == "2")
    ui.css("#accept-clipped").click()
    ui.css("#start-run").click()
    ui.until("run 2's page", lambda: ui.js("return location.hash").startswith("#/runs/2"))
    ui.until("run 2 completed", lambda: ui.run_state() == "completed")
    ui.until("its two points on the map", lambda: ui.map_points() == 2)

    # stop after the current point, from the queue on the runs page: the run ends completed
    ui.go("#/runs")
    ui.until("the start form", lambda: ui._visible("#preview-button")).click()
    ui.until("the map's preview", lambda: ui.attr("#preview .preview", "data-points") == "105")
    ui.css("#start-run").click()
    ui.until("run 3 running", lambda: ui.run_state() == "running" and ui.map_points() >= 1)
    ui.go("#/runs")
    ui.click("run 3's stop button", '#queue tr[data-run="3"] [data-action="stop"]')
    ui.until("run 3 completed", lambda: api.get("/runs/3").json()["state"] == "completed")
    assert api.get("/runs/3").json()["progress"]["points_done"] < 105
    ui.until("run 3 in the history", lambda: ui.all('#history tr[data-run="3"]'))

    # a tablet: the runs page fits the screen's width
    browser.set_window_size(*TABLET)
    ui.go("#/runs")
    ui.until("the runs table", lambda: ui.all('#history tr[data-run="3"]'))
    assert ui.js("return document.documentElement.scrollWidth <= window.innerWidth + 1")
    shots(browser, "runs-tablet")
    browser.set_window_size(*DESKTOP)


def test_a_viewer_sees_everything_and_no_control(
    service: tuple[str, dict[str, str]], browser: Any
) -> None:
    base, tokens = service
    http = httpx.Client(
        base_url=base, headers={"Authorization": f"Bearer {tokens['operator']}"}, timeout=30
    )
    r = http.post(
        "/runs",
        json={
            "bench": "sim-1",
            "sequence": {
                "name": "two-points",
                "version": 1,
                "steps": [{"type": "efficiency_map", "speeds_rpm": [500], "torques_nm": [10, 20]}],
            },
        },
    )
    assert r.status_code == 202, r.text
    ui = Console(browser, base)
    ui.sign_in(tokens["viewer"])
    assert "read only" in ui.css("#who").text
    ui.until("the sim-1 card", lambda: ui.all('[data-bench="sim-1"] .badge'))
    assert not ui.css('[data-stop="sim-1"]').is_displayed()
    # pressed anyway (the button forced on): the API refuses a viewer and the page says so
    ui.js("document.querySelector('[data-stop=\"sim-1\"]').click()")
    refused = ui.until(
        "the STOP refusal",
        lambda: "STOP of sim-1 refused (403)" in ui.css("#notice").text and ui.css("#notice").text,
    )
    assert "operator" in refused, refused
    assert http.get("/benches/sim-1").json()["stop_request"] is None  # nothing was recorded
    ui.go("#/runs/1")
    ui.until("both points on the map", lambda: ui.map_points() == 2)
    ui.until("the run completed", lambda: ui.run_state() == "completed")
    assert not ui.all("#run-head [data-action]")
    assert ui.all("#run-head") and "read only" in ui.css("#run-head").text
    # the token stays in this tab's session storage only
    assert ui.js("return sessionStorage.getItem('drivebench-token')") == tokens["viewer"]
    assert ui.js("return localStorage.length") == 0


def test_a_temperature_rise_shows_its_gradient_prediction_and_eta(
    fast_service: tuple[str, dict[str, str]], browser: Any, shots: Callable[[Any, str], None]
) -> None:
    """During the hold the run page and the runs list show the bench time, the current
    gradient, the predicted final temperature and the ETA to equilibrium (``progress.thermal``);
    aborted, the run keeps the heat-up curve so far (``thermal_0_partial``)."""
    base, tokens = fast_service
    http = httpx.Client(
        base_url=base, headers={"Authorization": f"Bearer {tokens['operator']}"}, timeout=30
    )
    r = http.post("/runs", json={"bench": "sim-1", "library": "temperature_rise"})
    assert r.status_code == 202, r.text
    ui = Console(browser, base)
    ui.sign_in(tokens["operator"])
    ui.go("#/runs/1")
    thermal = "#run-head [data-thermal]"
    ui.until(
        "a valid prediction and an ETA on the run page",
        lambda: all(ui.attr(thermal, f"data-{k}") for k in ("gradient", "predicted", "eta")),
    )
    progress = http.get("/runs/1").json()["progress"]
    assert progress["thermal"] and progress["bench_time_s"] > 900.0
    assert ui.attr(thermal, "data-thermal") == "winding_temp_c"
    text = ui.css(thermal).text
    assert re.search(r"gradient -?\d+\.\d\d K/h .*\(limit 2 K/h\)", text), text
    assert re.search(r"predicted final \d+\.\d ± \d+\.\d °C", text), text
    assert re.search(r"equilibrium in \d+:\d\d:\d\d bench", text), text
    temp = float(ui.attr(thermal, "data-temp") or "nan")
    assert temp < float(ui.attr(thermal, "data-predicted") or "nan") < 200.0  # °C, still rising
    assert float(ui.attr(thermal, "data-eta") or "nan") > 0.0
    shown = re.search(r"bench time (\d+:\d\d:\d\d)", ui.css("#run-head").text)
    assert shown and shown.group(1) != "0:00:00"  # it said 0.0 during the hold
    assert "predicted final" in ui.css("#thermal-text").text  # under the temperature plot
    assert not ui.css("#map-card").is_displayed()  # a hold has no map to fill
    shots(browser, "run-thermal")
    ui.go("#/runs")
    row = '#queue tr[data-run="1"] [data-thermal]'
    ui.until("the thermal progress in the queue", lambda: ui.attr(row, "data-predicted"))
    assert "K/h" in ui.css(row).text and "equilibrium" in ui.css(row).text

    # aborted mid-hold: the curve so far is a trace of the run
    assert http.post("/runs/1/abort", json={"reason": "enough"}).status_code == 202
    ui.go("#/runs/1")
    ui.until("the run aborted", lambda: ui.run_state() == "aborted")
    ui.until(
        "the partial heat-up curve",
        lambda: ui.all('#downloads [data-download="traces/thermal_0_partial.csv"]'),
    )
    assert not ui.all("#run-head [data-thermal]")  # the hold is over
