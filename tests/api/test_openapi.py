"""The OpenAPI document and the offline docs UI."""

from __future__ import annotations

import json
import re

from tests.api.conftest import Api

EXPECTED_ROUTES = {
    ("get", "/benches"),
    ("get", "/benches/{bench_id}"),
    ("post", "/sequences"),
    ("get", "/sequences"),
    ("get", "/sequences/{sequence_id}"),
    ("post", "/sequences/validate"),
    ("post", "/sequences/preview"),
    ("get", "/library"),
    ("post", "/runs"),
    ("get", "/runs"),
    ("get", "/runs/{run_id}"),
    ("post", "/runs/{run_id}/pause"),
    ("post", "/runs/{run_id}/resume"),
    ("post", "/runs/{run_id}/abort"),
    ("post", "/runs/{run_id}/stop"),
    ("get", "/runs/{run_id}/points"),
    ("get", "/runs/{run_id}/events"),
    ("get", "/runs/{run_id}/efficiency-map.csv"),
    ("get", "/runs/{run_id}/efficiency-map.png"),
    ("get", "/runs/{run_id}/traces/{name}.csv"),
    ("get", "/runs/{run_id}/stream"),
    ("get", "/health"),
}


def test_every_route_of_the_issue_exists_with_a_summary_and_examples(api: Api) -> None:
    spec = api.client.get("/openapi.json").json()
    ops = {(m, p): op for p, item in spec["paths"].items() for m, op in item.items()}
    assert EXPECTED_ROUTES <= set(ops)
    for key, op in ops.items():
        assert op.get("summary"), key
        text = json.dumps(op)
        assert '"example"' in text or '"examples"' in text, key


def test_operator_routes_declare_the_bearer_scheme(api: Api) -> None:
    spec = api.client.get("/openapi.json").json()
    assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    assert spec["paths"]["/runs"]["post"]["security"] == [{"HTTPBearer": []}]
    assert "security" not in spec["paths"]["/health"]["get"]


def test_docs_page_uses_only_assets_served_by_the_app(api: Api) -> None:
    page = api.client.get("/docs")
    assert page.status_code == 200
    html = page.text
    assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", html, re.I), html
    assets = re.findall(r'(?:src|href)="([^"]+)"', html)
    assert len(assets) >= 3  # script, stylesheet, favicon
    for url in assets:
        assert url.startswith("/"), url
        r = api.client.get(url)
        assert r.status_code == 200 and len(r.content) > 100, url
    assert "validatorUrl" in html and '"validatorUrl": null' in html.replace(" :", ":")
    assert api.client.get("/redoc").status_code == 404  # ReDoc would load from a CDN
