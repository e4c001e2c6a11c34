"""``drivebench sim params|step|hold|rga``: the simulated test bed from the command line.

- ``params``: print the parameters as JSON (the defaults, or with ``--params FILE`` applied).
- ``step``: a drive torque step at constant speed command (``--kind torque``) or a speed command
  step at constant drive torque command (``--kind speed``), from steady state; writes a CSV (and
  optionally a PNG) and prints the step metrics (peak-to-peak, regulation time).
- ``hold``: hold an operating point while the temperatures evolve; one CSV row every ``--every``.
- ``rga``: the relative gain |lambda_11(j w)| of eq. (8) (and |P21|, eq. 12) over frequency.

Every command takes ``--params FILE`` (JSON or YAML, any subset of the parameters). Bad
parameters or arguments exit with status 2 and a message naming the offending value.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path
from typing import Any

STEP_COLUMNS = (
    "t_s",
    "speed_rpm",
    "torque_nm",
    "drive_torque_nm",
    "dyno_torque_nm",
    "speed_cmd_rpm",
    "drive_torque_cmd_nm",
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
)
HOLD_COLUMNS = (
    "t_s",
    "speed_rpm",
    "torque_nm",
    "dc_voltage_v",
    "dc_current_a",
    "winding_temp_c",
    "housing_temp_c",
    "p_elec_w",
    "p_mech_w",
    "efficiency",
)


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "sim",
        help="run the simulated test bed (parameters, steps, holds, relative gain)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    cmds = p.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--params", type=Path, help="parameter file (JSON/YAML, any subset)")

    sp = cmds.add_parser("params", help="print the parameters as JSON")
    common(sp)
    sp.add_argument("--yaml", action="store_true", help="print YAML instead of JSON")
    sp.set_defaults(func=cmd_params)

    sp = cmds.add_parser("step", help="step response from steady state")
    common(sp)
    sp.add_argument("--kind", choices=("torque", "speed"), required=True)
    sp.add_argument("--from", dest="from_", type=float, required=True, help="N m or rpm")
    sp.add_argument("--to", type=float, required=True, help="N m or rpm")
    sp.add_argument("--at", type=float, default=0.1, help="step time, s (default 0.1)")
    sp.add_argument("--duration", type=float, default=1.0, help="record length, s (default 1)")
    sp.add_argument("--speed-rpm", type=float, default=1000.0, help="speed command (torque step)")
    sp.add_argument("--torque-nm", type=float, default=0.0, help="drive torque (speed step)")
    sp.add_argument("--decoupling", choices=("none", "p12", "full"), required=True)
    sp.add_argument("--noise", choices=("on", "off"), default="off", help="default off")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--dt", type=float, default=1e-3, help="sample time, s (default 0.001)")
    sp.add_argument(
        "--speed-band-rpm", type=float, help="speed regulation band (default 5%% of max deviation)"
    )
    sp.add_argument(
        "--torque-band-nm", type=float, help="torque regulation band (default 5%% of max deviation)"
    )
    sp.add_argument("--csv", type=Path, required=True)
    sp.add_argument("--png", type=Path)
    sp.set_defaults(func=cmd_step)

    sp = cmds.add_parser("hold", help="hold an operating point (temperatures evolve)")
    common(sp)
    sp.add_argument("--speed-rpm", type=float, required=True)
    sp.add_argument("--torque-nm", type=float, required=True)
    sp.add_argument("--duration-s", type=float, required=True)
    sp.add_argument("--every", type=float, default=1.0, help="row interval, s (default 1)")
    sp.add_argument("--decoupling", choices=("none", "p12", "full"), default="p12")
    sp.add_argument("--noise", choices=("on", "off"), default="on", help="default on")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--csv", type=Path, required=True)
    sp.set_defaults(func=cmd_hold)

    sp = cmds.add_parser("rga", help="relative gain lambda_11 over frequency")
    common(sp)
    sp.add_argument("--freq-hz", type=float, nargs="+", help="frequencies (default 1e-3..1e3)")
    sp.set_defaults(func=cmd_rga)
    return p


def _fail(message: str) -> int:
    print(f"drivebench sim: {message}", file=sys.stderr)
    return 2


def _load(args: argparse.Namespace) -> Any:
    from sim import SimParams

    return SimParams.load(args.params) if args.params else SimParams()


def _guard(func: Any) -> Any:
    """Turn the simulator's validation errors into a message and exit status 2."""

    def run(args: argparse.Namespace) -> int:
        from sim import ParamError

        try:
            return int(func(args))
        except ParamError as exc:
            where = f" (--params {args.params})" if getattr(args, "params", None) else ""
            return _fail(f"{exc}{where}")
        except (ValueError, OSError) as exc:
            return _fail(str(exc))

    return run


@_guard
def cmd_params(args: argparse.Namespace) -> int:
    params = _load(args)
    print(params.to_yaml() if args.yaml else params.to_json(), end="" if args.yaml else "\n")
    return 0


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} = {value} is invalid: must be > 0")


@_guard
def cmd_step(args: argparse.Namespace) -> int:
    import numpy as np

    from sim import Simulator
    from sim.analysis import step_metrics

    params = _load(args)
    _positive("--duration", args.duration)
    _positive("--dt", args.dt)
    if not 0 <= args.at < args.duration:
        raise ValueError(f"--at {args.at} is invalid: must be >= 0 and < --duration")
    sim = Simulator(params, seed=args.seed, noise=args.noise == "on", dt_s=args.dt)
    if args.kind == "torque":
        sim.settle(speed_rpm=args.speed_rpm, drive_torque_nm=args.from_, decoupling=args.decoupling)
    else:
        sim.settle(speed_rpm=args.from_, drive_torque_nm=args.torque_nm, decoupling=args.decoupling)
    before = sim.advance(args.at)
    if args.kind == "torque":
        sim.set_inputs(drive_torque_cmd_nm=args.to)
    else:
        sim.set_inputs(speed_cmd_rpm=args.to)
    after = sim.advance(args.duration - args.at)
    t = np.concatenate([before.t_s, after.t_s])
    ch = {k: np.concatenate([before.channels[k], after.channels[k]]) for k in STEP_COLUMNS[1:]}
    _write_csv(args.csv, STEP_COLUMNS, [t, *(ch[k] for k in STEP_COLUMNS[1:])])
    # metrics: speed against its command for a torque step; shaft torque against its
    # pre-step value for a speed step (the coupling the decoupler should remove), and the
    # controlled variable itself
    speed_ref = args.speed_rpm if args.kind == "torque" else args.to
    speed = step_metrics(t, ch["speed_rpm"], args.at, reference=speed_ref, band=args.speed_band_rpm)
    torque_ref = None if args.kind == "torque" else float(before.truth["torque_nm"][-1])
    torque = step_metrics(
        t, ch["torque_nm"], args.at, reference=torque_ref, band=args.torque_band_nm
    )
    print(f"{args.kind} step {args.from_} -> {args.to}, decoupling {args.decoupling}, dt {args.dt}")
    for name, m, unit in (("speed", speed, "rpm"), ("shaft torque", torque, "N m")):
        print(
            f"  {name}: peak-to-peak {m.peak_to_peak:.4g} {unit}, max deviation "
            f"{m.max_deviation:.4g} {unit} from {m.reference:.6g}, regulation time "
            f"{m.regulation_time_s * 1e3:.4g} ms (band +-{m.band:.3g} {unit})"
        )
    print(f"  wrote {args.csv}")
    if args.png:
        _plot_step(args, t, ch)
        print(f"  wrote {args.png}")
    return 0


def _plot_step(args: argparse.Namespace, t: Any, ch: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    ax1.plot(t, ch["speed_rpm"], label="speed")
    ax1.plot(t, ch["speed_cmd_rpm"], "--", label="speed command")
    ax1.set_ylabel("speed, r/min")
    ax1.legend(loc="best")
    ax2.plot(t, ch["torque_nm"], label="shaft torque T''")
    ax2.plot(t, ch["drive_torque_cmd_nm"], "--", label="drive torque command")
    ax2.plot(t, ch["dyno_torque_nm"], ":", label="dynamometer torque")
    ax2.set_ylabel("torque, N m")
    ax2.set_xlabel("time, s")
    ax2.legend(loc="best")
    fig.suptitle(f"{args.kind} step {args.from_} -> {args.to}, decoupling {args.decoupling}")
    fig.tight_layout()
    fig.savefig(args.png, dpi=110)
    plt.close(fig)


@_guard
def cmd_hold(args: argparse.Namespace) -> int:
    import numpy as np

    from sim import Simulator
    from sim.efficiency import efficiency

    params = _load(args)
    _positive("--duration-s", args.duration_s)
    _positive("--every", args.every)
    sim = Simulator(params, seed=args.seed, noise=args.noise == "on")
    if args.every < sim.dt_s:
        raise ValueError(f"--every {args.every} is invalid: must be >= the sample time {sim.dt_s}")
    sim.settle(speed_rpm=args.speed_rpm, drive_torque_nm=args.torque_nm, decoupling=args.decoupling)
    every_n = round(args.every / sim.dt_s)
    total_n = round(args.duration_s / sim.dt_s)
    chunk_n = max(every_n, (60_000 // every_n) * every_n)  # about a minute per block
    wall = time.perf_counter()
    rows: list[Any] = []
    done = 0
    while done < total_n:
        n = min(chunk_n, total_n - done)
        blk = sim.advance(n * sim.dt_s)
        pick = np.arange(every_n - 1 - (done % every_n), n, every_n)
        c = blk.channels
        p_elec = c["dc_voltage_v"][pick] * c["dc_current_a"][pick]
        p_mech = c["torque_nm"][pick] * c["speed_rpm"][pick] * (np.pi / 30.0)
        rows.append(
            np.column_stack(
                [
                    blk.t_s[pick],
                    *(c[k][pick] for k in HOLD_COLUMNS[1:7]),
                    p_elec,
                    p_mech,
                    efficiency(p_mech, p_elec),
                ]
            )
        )
        done += n
    wall = time.perf_counter() - wall
    table = np.vstack(rows) if rows else np.empty((0, len(HOLD_COLUMNS)))
    _write_csv(args.csv, HOLD_COLUMNS, list(table.T))
    print(
        f"hold {args.speed_rpm} rpm, {args.torque_nm} N m for {args.duration_s} s: winding "
        f"{sim.winding_temp_c:.2f} C, housing {sim.housing_temp_c:.2f} C "
        f"({wall:.3g} s wall, {args.duration_s / max(wall, 1e-9):.0f}x real time)"
    )
    print(f"  wrote {len(table)} rows to {args.csv}")
    return 0


@_guard
def cmd_rga(args: argparse.Namespace) -> int:
    import numpy as np

    from sim.analysis import lambda_11, p21_response

    params = _load(args)
    freqs = np.asarray(args.freq_hz if args.freq_hz else np.logspace(-3, 3, 13), dtype=float)
    if np.any(freqs < 0) or not np.all(np.isfinite(freqs)):
        raise ValueError("--freq-hz values must be finite and >= 0")
    lam = lambda_11(params, freqs)
    p21 = p21_response(params, freqs)
    jdn = params.j_dn
    print(
        f"lambda_11 (eq. 8): s->0 B_D/(B_M+B_D) = {params.b_d / params.b_total:.4f}, "
        f"s->inf J_DN/(J_M+J_DN) = {jdn / (params.j_m + jdn):.4f}"
    )
    print(f"{'freq_hz':>12} {'|lambda_11|':>12} {'phase_deg':>10} {'|P21|':>10}")
    for f, lv, pv in zip(freqs, lam, p21, strict=True):
        print(f"{f:12.4g} {abs(lv):12.5f} {np.degrees(np.angle(lv)):10.3f} {abs(pv):10.5f}")
    return 0


def _write_csv(path: Path, header: tuple[str, ...], columns: list[Any]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in zip(*columns, strict=True):
            w.writerow([f"{float(v):.10g}" for v in row])
