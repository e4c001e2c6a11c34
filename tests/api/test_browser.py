"""A real browser (Debian's headless chromium) on the offline docs UI.

Outside network access is blocked (every host name resolves to nothing except 127.0.0.1, and
every proxied request goes to a closed port), so the page only renders if the app serves every
asset itself. An authorised "Try it out" on ``GET /runs`` must answer 200.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import uvicorn

from service.api.app import create_app
from service.settings import Settings
from service.store import Repository, connect
from service.store.testing import fresh_database

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
WAIT_S = 60
OP = "#operations-runs-list_runs_runs_get"  # GET /runs in Swagger UI


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port  # closed again when we return: nothing listens there


@pytest.fixture
def live_server(tmp_path: Path) -> Iterator[tuple[str, str]]:
    """(base URL, operator token) of the app served by uvicorn on 127.0.0.1."""
    with fresh_database("sqlite", tmp_path) as url:
        engine, sessions = connect(url)
        repo = Repository(sessions)
        secret, _ = repo.create_token("operator", "browser")
        app = create_app(Settings(database_url=url), repo=repo)
        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        sock.listen(64)  # connections wait in the backlog until uvicorn accepts them
        port = sock.getsockname()[1]
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
        thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
        thread.start()
        try:
            yield f"http://127.0.0.1:{port}", secret
        finally:
            server.should_exit = True
            thread.join(30)
            sock.close()
            engine.dispose()


def offline_chromium_options(profile_dir: Path, window: tuple[int, int]) -> Any:
    """Debian's headless Chromium, kept off the network: the flags this machine needs (no
    background networking: it floods a closed network) and every host but 127.0.0.1 unresolvable
    and behind a proxy that refuses, so a page that reaches elsewhere fails visibly."""
    from selenium import webdriver

    assert CHROMIUM.exists() and CHROMEDRIVER.exists(), "apt-get install chromium chromium-driver"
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
        f"--user-data-dir={profile_dir}",
        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
        f"--proxy-server=http://127.0.0.1:{closed_port()}",
        "--proxy-bypass-list=127.0.0.1",
        f"--window-size={window[0]},{window[1]}",
    ):
        options.add_argument(flag)
    return options


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = offline_chromium_options(tmp_path / "chromium-profile", (1400, 1000))
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        yield driver
    finally:
        driver.quit()


def test_docs_render_offline_and_try_it_out_on_get_runs_answers_200(
    live_server: tuple[str, str], browser: Any
) -> None:
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    base, token = live_server
    wait = WebDriverWait(browser, WAIT_S)
    browser.get(f"{base}/docs")
    title = wait.until(ec.visibility_of_element_located((By.CSS_SELECTOR, ".info .title")))
    assert "drivebench" in title.text

    # the outside world really is unreachable from this browser
    with pytest.raises(WebDriverException, match="ERR_"):
        browser.get("https://cdn.jsdelivr.net/npm/swagger-ui-dist@5/swagger-ui.css")
    browser.get(f"{base}/docs")
    wait.until(ec.visibility_of_element_located((By.CSS_SELECTOR, ".info .title")))

    # Authorize with the operator token
    browser.find_element(By.CSS_SELECTOR, "button.authorize").click()
    field = wait.until(ec.visibility_of_element_located((By.CSS_SELECTOR, ".auth-container input")))
    field.send_keys(token)
    browser.find_element(By.CSS_SELECTOR, ".auth-btn-wrapper button.authorize").click()
    browser.find_element(By.CSS_SELECTOR, ".auth-btn-wrapper button.btn-done").click()

    # GET /runs -> Try it out -> Execute
    op = wait.until(ec.element_to_be_clickable((By.ID, "operations-runs-list_runs_runs_get")))
    op.find_element(By.CSS_SELECTOR, ".opblock-summary").click()
    wait.until(
        ec.element_to_be_clickable(
            (By.CSS_SELECTOR, "#operations-runs-list_runs_runs_get button.try-out__btn")
        )
    ).click()
    wait.until(
        ec.element_to_be_clickable(
            (By.CSS_SELECTOR, "#operations-runs-list_runs_runs_get button.execute")
        )
    ).click()
    status = wait.until(
        ec.visibility_of_element_located(
            (
                By.CSS_SELECTOR,
                f"{OP} .live-responses-table tr.response .response-col_status",
            )
        )
    )
    assert status.text.strip().startswith("200"), status.text
    body = browser.find_element(
        By.CSS_SELECTOR, "#operations-runs-list_runs_runs_get .live-responses-table .microlight"
    ).text
    assert '"total"' in body and '"items"' in body
