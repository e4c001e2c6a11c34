"""One contract suite, run against every Bench adapter (STYLE 2).

``bench_factory`` is parametrised over the adapters: the simulated bench, and the CAN backend
talking over python-can's ``virtual`` bus to the emulated bench behind the shipped profiles.
"""

from __future__ import annotations

import functools
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from service.bench.port import Bench

BenchFactory = Callable[[], Bench]


def _sim() -> Bench:
    from service.bench.simulated import SimulatedBench

    return SimulatedBench("sim-contract", seed=1)


#: receive timeouts of the CAN benches in this suite: the contract is not about timeouts (the
#: fault tests in tests/integration/can/test_faults.py are), and the emulator runs in the test
#: process, where a loaded machine's scheduling gaps would otherwise trip the shipped 40-50 ms ones
CONTRACT_RX_TIMEOUT_S = 0.25


@functools.cache
def _profile_dir() -> Path:
    return Path(tempfile.mkdtemp(prefix="drivebench-contract-"))


def _can(profile: str) -> BenchFactory:
    def factory() -> Bench:
        from service.bench.canbus import open_can_bench
        from tests.can_helpers import relaxed_profile

        path = relaxed_profile(_profile_dir(), CONTRACT_RX_TIMEOUT_S, profile)
        return open_can_bench(path, interface="virtual", emulate=True, seed=1)

    return factory


def _can_float_mux() -> Bench:
    """The bench of ``tests/can_fixtures.py``: two DBC files (one profile included), IEEE float
    commands, a multiplexed status message, periods from the DBCs, no housing temperature."""
    from service.bench.canbus import open_can_bench
    from tests.can_fixtures import write_lab

    path = write_lab(_profile_dir() / "float-mux")
    return open_can_bench(path, interface="virtual", emulate=True, seed=1)


ADAPTERS: dict[str, BenchFactory] = {
    "sim": _sim,
    "can-default": _can("drivebench-default"),
    "can-labx": _can("labx-inverter-b"),
    "can-float-mux": _can_float_mux,
    # issue 10: a device protocol (enable lockout, VSM state, direction bit; float signals and
    # polled messages; CiA 402 without DC current)
    "can-cmpm": _can("cm-pm-inverter"),
    "can-odx": _can("odx-float-drive"),
    "can-co402": _can("co402-drive"),
}


@pytest.fixture(params=sorted(ADAPTERS))
def bench_factory(request: pytest.FixtureRequest) -> BenchFactory:
    return ADAPTERS[request.param]


@pytest.fixture
def bench(bench_factory: BenchFactory) -> Iterator[Bench]:
    b = bench_factory()
    with b:
        yield b
