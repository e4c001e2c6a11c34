"""The console's page and assets are served by the service itself, with a policy that keeps the
page's requests on this host; ``GET /whoami`` tells the page the caller's role. (The console in
a browser: ``test_console.py``.)"""

from __future__ import annotations

import re
from importlib.resources import files
from urllib.parse import quote

from tests.api.conftest import Api

ASSETS = (
    "console.js",
    "api.js",
    "dom.js",
    "controls.js",
    "benches.js",
    "runs.js",
    "run.js",
    "runplots.js",
    "plot.js",
    "console.css",
    "vendor/js-yaml.min.mjs",
    "vendor/js-yaml.LICENSE",
)


def test_the_console_and_its_assets_need_no_token_and_name_no_other_host(api: Api) -> None:
    r = api.client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    csp = r.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "connect-src 'self'" in csp
    assert "script-src 'self'" in csp and "frame-ancestors 'none'" in csp
    for ref in re.findall(r'(?:src|href)="([^"]+)"', r.text):
        assert ref.startswith(("/", "#", "data:")), ref  # nothing from another host
        if ref.startswith("/console-static/"):
            assert api.client.get(ref).status_code == 200, ref
    for asset in ASSETS:
        got = api.client.get(f"/console-static/{asset}")
        assert got.status_code == 200, asset
        # installed with the package (package data), not only in the source tree
        assert (files("service.api.console") / "static" / asset).is_file()
    assert "/" not in api.client.get("/openapi.json").json()["paths"]  # a page, not an API


def test_whoami_names_the_token_and_its_role(api: Api) -> None:
    for role in ("viewer", "operator", "admin"):
        r = api.get("/whoami", role=role)
        assert r.status_code == 200, r.text
        assert r.json() == {"name": f"{role}-1", "role": role}
    r = api.client.get("/whoami")
    assert r.status_code == 401 and "missing bearer token" in r.json()["detail"]


def test_a_step_response_trace_downloads_by_its_name(api: Api) -> None:
    """A trace is named after its step's label, with '->' and parentheses in it: the console's
    step-response plot and download fetch it by that name."""
    api.start(library="step_torque")
    assert api.run_next()
    traces = api.get("/runs/1/traces").json()
    assert traces and any("->" in t["name"] and "(" in t["name"] for t in traces)
    for t in traces:
        r = api.get(f"/runs/1/traces/{quote(t['name'])}.csv")
        assert r.status_code == 200, (t["name"], r.text)
        assert r.text.splitlines()[0].split(",") == t["column_names"]
    assert api.get("/runs/1/traces/no%20such%20trace.csv").status_code == 404
    assert api.get("/runs/1/traces/bad%07bell.csv").status_code == 422
