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


def _can(profile: str) -> BenchFactory:
    def factory() -> Bench:
        from service.bench.canbus import open_can_bench

        return open_can_bench(profile, interface="virtual", emulate=True, seed=1)

    return factory


ADAPTERS: dict[str, BenchFactory] = {
    "sim": _sim,
    "can-default": _can("drivebench-default"),
    "can-labx": _can("labx-inverter-b"),
}


@pytest.fixture(params=sorted(ADAPTERS))
def bench_factory(request: pytest.FixtureRequest) -> BenchFactory:
    return ADAPTERS[request.param]


@pytest.fixture
def bench(bench_factory: BenchFactory) -> Iterator[Bench]:
    b = bench_factory()
    with b:
        yield b
