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


def test_the_schema_declares_what_the_service_refuses(api: Api) -> None:
    """What schemathesis generates from (tests/api/test_schemathesis.py): the sequence document
    in the language's own schema, exactly one source and no nulls for a run, the shipped names,
    text without NUL, 429 wherever a token is checked, the holds' limits."""
    spec = api.client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]
    body = spec["paths"]["/sequences"]["post"]["requestBody"]["content"]["application/json"]
    assert body["schema"]["$ref"] == "#/components/schemas/Sequence"
    run = schemas["RunCreate"]
    assert run["properties"]["sequence"]["$ref"] == "#/components/schemas/Sequence"
    assert run["oneOf"] == [
        {"required": ["sequence"]},
        {"required": ["sequence_id"]},
        {"required": ["library"]},
    ]
    assert "efficiency_map" in run["properties"]["library"]["enum"]
    assert all(
        "anyOf" not in p and "default" not in p
        for n, p in run["properties"].items()
        if n not in ("start", "accept_clipped")  # choices with a default, not sources
    )
    label = schemas["SetPointStep"]["properties"]["label"]["anyOf"][0]
    assert label["pattern"] == "^[^\\u0000]*$"
    assert (
        schemas["ActionRequest"]["properties"]["reason"]["anyOf"][0]["pattern"] == label["pattern"]
    )
    assert schemas["HoldStep"]["properties"]["duration_s"]["maximum"] == 86400
    assert schemas["TokenCreate"]["properties"]["expires_in_s"]["anyOf"][0]["minimum"] == 1
    for path, item in spec["paths"].items():
        for method, op in item.items():
            if "401" in op["responses"]:
                assert "429" in op["responses"], (method, path)


def test_every_answer_carries_its_request_id_and_a_405_lists_every_method(api: Api) -> None:
    r = api.client.get("/health", headers={"X-Request-ID": "lab-42"})
    assert r.headers["x-request-id"] == "lab-42"
    r = api.client.request("OPTIONS", "/runs")
    assert r.status_code == 405 and r.headers["allow"] == "GET, POST"
    r = api.client.request("OPTIONS", "/sequences/validate")
    assert r.status_code == 405 and r.headers["allow"] == "POST"
