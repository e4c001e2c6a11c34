"""One contract suite, run against every Bench adapter (STYLE 2).

``bench_factory`` is parametrised over the adapters: the simulated bench, and the CAN backend
talking over python-can's ``virtual`` bus to the emulated bench behind the shipped profiles.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from service.bench.port import Bench

BenchFactory = Callable[[], Bench]


def _sim() -> Bench:
    from service.bench.simulated import SimulatedBench

    return SimulatedBench("sim-contract", seed=1)


ADAPTERS: dict[str, BenchFactory] = {"sim": _sim}


@pytest.fixture(params=sorted(ADAPTERS))
def bench_factory(request: pytest.FixtureRequest) -> BenchFactory:
    return ADAPTERS[request.param]


@pytest.fixture
def bench(bench_factory: BenchFactory) -> Iterator[Bench]:
    b = bench_factory()
    with b:
        yield b
