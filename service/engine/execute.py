"""Run a compiled plan on a bench: the one wiring of plan, limits and runner, shared by the
worker, ``drivebench run`` and the tests.

The plan (``sequences.compile_sequence``) was checked against the ratings it carries; a bench
whose ratings differ from them is refused before anything moves (``PlanMismatch``): compile the
sequence again for that bench.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from sequences import Plan
from sequences.channels import MissingChannel, decoupling_refusal, fit_to_channels
from sequences.envelope import ratings_of
from sequences.steps import Step
from service.bench.commands import DECOUPLING_MODES
from service.bench.features import decoupling_missing, unavailable_channels
from service.bench.port import Bench, SampleBlock
from service.engine.control import RunControl
from service.engine.plausibility import Plausibility
from service.engine.records import EventRecord, Sink
from service.engine.runner import Runner, RunOutcome
from service.engine.supervisor import Limits


class PlanMismatch(ValueError):
    """The plan was compiled for other ratings than the bench has, or needs a channel the
    bench does not measure."""


def check_ratings(plan: Plan, bench: Bench) -> None:
    actual = ratings_of(bench.ratings)
    differ = [
        f"{k}: plan {plan.ratings.get(k)!r}, bench {v!r}"
        for k, v in actual.items()
        if k in plan.ratings and float(plan.ratings[k]) != v
    ]
    if differ:
        raise PlanMismatch(
            f"the plan of {plan.name!r} was compiled for other ratings than bench "
            f"{bench.name} has ({'; '.join(differ)}); submit the sequence again for this bench"
        )


def check_channels(plan: Plan, bench: Bench) -> tuple[list[Step], list[str]]:
    """The plan's steps fitted to the channels the bench measures (``engine.channels``), and
    what was left out; :class:`PlanMismatch` where the plan cannot run without a channel."""
    try:
        return fit_to_channels(plan.steps, plan.limits, unavailable_channels(bench), bench.name)
    except MissingChannel as exc:
        raise PlanMismatch(f"the plan of {plan.name!r}: {exc}") from exc


def check_decoupling(plan: Plan, bench: Bench) -> None:
    """:class:`PlanMismatch` if the plan sets a decoupling mode the bench cannot realise
    (``features.PartialDecoupling``), naming the step and what the bench lacks: refused before
    anything moves, not at the step."""
    missing: dict[str, list[str]] = {m: decoupling_missing(bench, m) for m in DECOUPLING_MODES}
    why = decoupling_refusal(plan.steps, missing, bench.name)
    if why is not None:
        raise PlanMismatch(f"the plan of {plan.name!r}: {why}")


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
    plausibility: Plausibility | None = None,
) -> RunOutcome:
    """Execute ``plan`` on ``bench`` to its end (the bench ends in ``safe_stop()``); with
    ``plausibility``, every measured point is judged against the bench's calibration."""
    check_ratings(plan, bench)
    check_decoupling(plan, bench)
    steps, notes = check_channels(plan, bench)
    for note in notes:
        sink.event(EventRecord(bench.time_s, "info", note, {"unavailable": note}))
    runner = Runner(
        bench,
        steps,
        sink,
        control=control,
        limits=Limits.from_ratings(bench.ratings, dict(plan.limits) or None),
        skip_points=frozenset(skip_points),
        block_s=block_s,
        run_label=label,
        on_block=on_block,
        plausibility=plausibility,
    )
    return runner.run()
