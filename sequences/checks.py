"""The checks of a sequence against the bench: each returns the ``ErrorDetail`` of every problem.

The planner (``sequences.planner``) calls them as it walks the document, so that every problem is
reported at once, each naming the step, the field, the value and the limit:

* ``check_limits``: a sequence's own limits may only tighten the ratings;
* ``point_errors``: a commanded point outside the envelope (torque, speed, power);
* ``steady_errors``: merged steady settings whose ``min_s`` or ``window_s`` exceed ``max_s``;
* ``cooldown_errors``: a map's cooldown threshold at or above the temperature alarm;
* ``map_empty_error``: a map whose every grid point lies outside the envelope.
"""

from __future__ import annotations

from sequences.envelope import RATING_NAMES, Envelope, Quantity, RatingsLike
from sequences.errors import ErrorDetail, where
from sequences.models import CooldownRule, Limits, SteadySettings


def check_limits(ratings: RatingsLike, limits: Limits | None) -> list[ErrorDetail]:
    """A sequence's limits may only tighten the ratings."""
    if limits is None:
        return []
    out: list[ErrorDetail] = []
    for key in RATING_NAMES:
        own = getattr(limits, key)
        rating = float(getattr(ratings, key))
        if own is not None and own > rating:
            out.append(
                ErrorDetail(
                    type="limit_above_rating",
                    msg=(
                        f"limits.{key} = {own:g} exceeds the bench rating ratings.{key} = "
                        f"{rating:g}: a sequence's limits may only tighten the ratings"
                    ),
                    loc=("limits", key),
                    field=f"limits.{key}",
                    value=own,
                    limit=rating,
                    limit_name=f"ratings.{key}",
                )
            )
    err = limits.max_speed_error_rpm
    if err is not None and err > ratings.max_speed_rpm:
        out.append(
            ErrorDetail(
                type="limit_above_rating",
                msg=(
                    f"limits.max_speed_error_rpm = {err:g} rpm exceeds ratings.max_speed_rpm = "
                    f"{ratings.max_speed_rpm:g} rpm"
                ),
                loc=("limits", "max_speed_error_rpm"),
                field="limits.max_speed_error_rpm",
                value=err,
                limit=float(ratings.max_speed_rpm),
                limit_name="ratings.max_speed_rpm",
            )
        )
    return out


def commanded_fields(speed: str | None, torque: str | None) -> dict[Quantity, str | None]:
    """The document field behind each quantity of a point; power is the torque's fault when the
    step commands a torque, else the speed's."""
    return {"speed": speed, "torque": torque, "power": torque or speed}


def point_errors(
    env: Envelope,
    step: int,
    step_type: str,
    speed_rpm: float,
    torque_nm: float,
    fields: dict[Quantity, str | None],
    loc_prefix: tuple[str | int, ...] = (),
) -> list[ErrorDetail]:
    """Errors of a commanded point. ``fields`` names the document field behind each quantity
    (``None``: not commanded by this step, so not this step's fault)."""
    out: list[ErrorDetail] = []
    for v in env.violations(speed_rpm, torque_nm):
        name = fields.get(v.quantity)
        if name is None:
            continue
        path = ".".join([*(str(p) for p in loc_prefix), name])
        out.append(
            ErrorDetail(
                type="over_limit",
                msg=f"{where(step, None, step_type)}: " + v.text(path, speed_rpm, torque_nm),
                loc=("steps", step, *loc_prefix, name),
                step=step,
                field=path,
                value=v.value,
                limit=v.bound.value,
                limit_name=v.bound.name,
            )
        )
    return out


def steady_errors(
    i: int | None, step_type: str | None, s: SteadySettings, prefix: str
) -> list[ErrorDetail]:
    """``min_s`` and ``window_s`` of fully merged settings must not exceed ``max_s``: checked
    where the settings are used, since either may be inherited from the sequence's defaults."""
    out: list[ErrorDetail] = []
    pre = f"{prefix}." if prefix else ""
    loc_head: tuple[str | int, ...] = ("steps", i) if i is not None else ()
    loc_mid: tuple[str, ...] = (prefix,) if prefix else ()
    assert s.min_s is not None and s.max_s is not None and s.window_s is not None
    for name, value in (("min_s", s.min_s), ("window_s", s.window_s)):
        if value > s.max_s:
            out.append(
                ErrorDetail(
                    type="over_limit",
                    msg=(
                        f"{where(i, pre + name, step_type)} = {value:g} s exceeds "
                        f"{pre}max_s = {s.max_s:g} s (inherited settings included)"
                    ),
                    loc=(*loc_head, *loc_mid, name),
                    step=i,
                    field=pre + name,
                    value=value,
                    limit=s.max_s,
                    limit_name=f"{pre}max_s",
                )
            )
    return out


def cooldown_errors(env: Envelope, i: int, step_type: str, cool: CooldownRule) -> list[ErrorDetail]:
    """A cooldown must start below the temperature alarm, or the alarm ends the run first."""
    bound = env.temperature(cool.channel)
    if cool.above_c < bound.value:
        return []
    return [
        ErrorDetail(
            type="over_limit",
            msg=(
                f"{where(i, 'cooldown.above_c', step_type)} = {cool.above_c:g} C is not "
                f"below {bound.name} = {bound.value:g} C: the run would be aborted "
                f"before the cooldown starts"
            ),
            loc=("steps", i, "cooldown", "above_c"),
            step=i,
            field="cooldown.above_c",
            value=cool.above_c,
            limit=bound.value,
            limit_name=bound.name,
        )
    ]


def map_empty_error(env: Envelope, i: int, step_type: str, n_clipped: int) -> ErrorDetail:
    """Every grid point of a map was clipped: nothing would be measured."""
    return ErrorDetail(
        type="map_empty",
        msg=(
            f"{where(i, None, step_type)}: all {n_clipped} grid points lie outside "
            f"the envelope (torque {env.torque.value:g} N m, speed "
            f"{env.speed.value:g} rpm, power {env.power.value:g} W)"
        ),
        loc=("steps", i),
        step=i,
        value=n_clipped,
    )
