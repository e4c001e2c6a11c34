"""Run a compiled plan on a bench: the one wiring of plan, limits and runner, shared by the
worker, ``drivebench run`` and the tests.

The plan (``sequences.compile_sequence``) was checked against the ratings it carries; a bench
whose ratings differ from them is refused before anything moves (``PlanMismatch``): compile the
sequence again for that bench.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from sequences import Plan
from service.bench.port import Bench, SampleBlock
from service.engine.control import RunControl
from service.engine.records import Sink
from service.engine.runner import Runner, RunOutcome
from service.engine.supervisor import Limits

#: the ratings a plan records (sequences' view of them)
_RATING_KEYS = (
    "max_torque_nm",
    "max_speed_rpm",
    "max_power_w",
    "max_winding_temp_c",
    "max_housing_temp_c",
)


class PlanMismatch(ValueError):
    """The plan was compiled for other ratings than the bench has."""


def check_ratings(plan: Plan, bench: Bench) -> None:
    actual = bench.ratings.model_dump()
    differ = [
        f"{k}: plan {plan.ratings.get(k)!r}, bench {actual[k]!r}"
        for k in _RATING_KEYS
        if k in plan.ratings and float(plan.ratings[k]) != float(actual[k])
    ]
    if differ:
        raise PlanMismatch(
            f"the plan of {plan.name!r} was compiled for other ratings than bench "
            f"{bench.name} has ({'; '.join(differ)}); submit the sequence again for this bench"
        )


def execute(
    bench: Bench,
    plan: Plan,
    sink: Sink,
    *,
    control: RunControl | None = None,
    skip_points: Iterable[int] = (),
    on_block: Callable[[SampleBlock], None] | None = None,
    label: str = "run",
    block_s: float = 0.1,
) -> RunOutcome:
    """Execute ``plan`` on ``bench`` to its end (the bench ends in ``safe_stop()``)."""
    check_ratings(plan, bench)
    runner = Runner(
        bench,
        plan.steps,
        sink,
        control=control,
        limits=Limits.from_ratings(bench.ratings, dict(plan.limits) or None),
        skip_points=frozenset(skip_points),
        block_s=block_s,
        run_label=label,
        on_block=on_block,
    )
    return runner.run()
