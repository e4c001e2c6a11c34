"""``POST /benches/{id}/stop`` measured with real processes: ``drivebench serve --pace N`` (the API
and the bench's worker, each a process of its own) on a fresh SQLite file and on a PostgreSQL
schema of its own (the helpers of ``benchmarks/reliability.py``).

1. ``idle``: ``--repeats`` stops of an idle bench: the answer time of each POST (this script's
   monotonic clock around the request), and the time until ``GET /benches/sim-1`` shows the
   stop carried out (``stop_request.pending`` false, ``last_stop`` with the sample after it),
   polled every 20 ms;
2. ``running``: the shipped map at ``--pace``; after its first point, one stop: its answer time,
   the time until the run is ``aborted`` and until the stop is recorded; ``--runs`` times.

Every stop's sample is checked at rest (|speed| < 5 rpm, |torque| < 1 N m, nothing commanded).
Prints the load average before and after (other work shares this machine) and one table.
Usage::

    .venv/bin/python benchmarks/bench_stop.py [--backend sqlite|postgresql|both]
        [--repeats 20] [--runs 3] [--pace 20]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))

import reliability as rel


def at_rest(sample: dict[str, Any] | None) -> bool:
    return bool(
        sample
        and abs(sample.get("speed_rpm") or 0.0) < 5.0
        and abs(sample.get("torque_nm") or 0.0) < 1.0
        and sample.get("drive_torque_cmd_nm") == 0.0
        and sample.get("speed_cmd_rpm") == 0.0
    )


def stop(http: httpx.Client) -> tuple[float, dict[str, Any]]:
    t0 = time.perf_counter()
    r = http.post(f"/benches/{rel.BENCH}/stop", json={"reason": "benchmark"})
    took = time.perf_counter() - t0
    if r.status_code != 202:
        raise rel.CaseError(f"POST stop: {r.status_code} {r.text}")
    body: dict[str, Any] = r.json()
    return took, body


def served(http: httpx.Client, number: int) -> Any:
    def check() -> bool:
        bench = http.get(f"/benches/{rel.BENCH}").json()
        request = bench.get("stop_request") or {}
        return request.get("number", 0) >= number and not request.get("pending", True)

    return check


def last_stop(http: httpx.Client) -> dict[str, Any]:
    stopped: dict[str, Any] = http.get(f"/benches/{rel.BENCH}").json()["last_stop"]
    return stopped


def ms(values: list[float]) -> str:
    return f"median {statistics.median(values) * 1000:.1f} ms, max {max(values) * 1000:.1f} ms"


def measure(backend: str, args: argparse.Namespace) -> dict[str, str]:
    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        with rel.database(backend, tmp) as url:
            token = rel.make_token(tmp, url)
            serve = rel.Serve(tmp, "--database-url", url, "--pace", str(args.pace))
            try:
                serve.wait_ready()
                http = rel.client(serve.url, token)
                rel.wait_until(rel.bench_is(http, "idle"), 30, "bench idle")
                answers, done, rest = [], [], 0
                for i in range(args.repeats):
                    took, body = stop(http)
                    answers.append(took)
                    done.append(
                        rel.wait_until(served(http, body["request"]["number"]), 30, "stop served")
                    )
                    rest += at_rest(last_stop(http)["sample"])
                    if i == 0:
                        answers.pop(0)  # the first request warms the API up
                out["idle: answer"] = ms(answers)
                out["idle: stop recorded after"] = ms(done)
                out["idle: sample at rest"] = f"{rest}/{args.repeats}"
                answers, aborted, done, rest = [], [], [], 0
                for _ in range(args.runs):
                    run_id = rel.start_run(http)
                    rel.wait_until(rel.points_done_at_least(http, run_id, 1), 120, "first point")
                    took, body = stop(http)
                    answers.append(took)
                    if body["aborted_run_ids"] != [run_id]:
                        raise rel.CaseError(f"the stop aborted {body['aborted_run_ids']}")
                    aborted.append(
                        rel.wait_until(rel.state_is(http, run_id, "aborted"), 30, "aborted")
                    )
                    done.append(
                        rel.wait_until(served(http, body["request"]["number"]), 30, "stop served")
                    )
                    rest += at_rest(last_stop(http)["sample"])
                out["running: answer"] = ms(answers)
                out["running: run aborted after"] = ms(aborted)
                out["running: stop recorded after"] = ms(done)
                out["running: sample at rest"] = f"{rest}/{args.runs}"
            finally:
                serve.stop()
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", choices=("sqlite", "postgresql", "both"), default="both")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--pace", type=float, default=20.0)
    args = parser.parse_args()
    backends = ["sqlite", "postgresql"] if args.backend == "both" else [args.backend]
    print(f"load average before: {rel.load_average()}")
    results = {b: measure(b, args) for b in backends}
    print(f"load average after: {rel.load_average()}")
    rows = list(next(iter(results.values())))
    width = max(len(r) for r in rows)
    print(f"{'':{width}}  " + "  |  ".join(f"{b:38}" for b in backends))
    for row in rows:
        print(f"{row:{width}}  " + "  |  ".join(f"{results[b][row]:38}" for b in backends))
    return 0


if __name__ == "__main__":
    sys.exit(main())
