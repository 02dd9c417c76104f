"""Per ECU cycle, what the ECU believes against what the truck does, for one of the gear
scan's tip-ins or tip-outs (``bench/gear_scan.py``: 1100 rpm in ``--gear``, the same
sensor noise as there).

The table a control engineer reads a crossing, an impact or a rebound off: one line per
10 ms ECU cycle from ``--from`` to ``--to`` seconds after the demand step (negative: before
it), each column the ECU's estimate / the truck's truth at that sample instant.

- ``req`` the clutch request (Nm), ``ph`` the observer controller's phase (0 contact,
  1 crossing, 2 hand-back), ``cap`` the clutch capacity (Nm: the ECU's actuator model /
  the truck's actuator), ``slip`` the truck's clutch slip, engine minus gearbox input
  (rad/s at the engine);
- ``clutch``: L locked, + slipping with the engine faster, - slower: the position
  observer's clutch model / the truck's clutch;
- ``fd``: the final-drive side (+1 drive flank, -1 coast, 0 gap; the ECU's is its filter's
  mode, the one the hand-back starts on) and ``fd pos`` its gap position (mrad at the
  pinion, the half-gap is the ``hg`` of the header);
- ``gb`` and ``gb pos``: the gearbox mesh's side and gap position (mrad at the output
  shaft);
- ``T``: the shaft torque at the wheel (N·m; the ECU's lumped shafts' k·s + c·Δω against
  the truck's drive shafts), ``w_os``: the gearbox output-shaft speed (rad/s);
- ``events``: what the position observer's switching logic did in that cycle, in order
  (``BacklashPositionObserver.events``: "fd opens", "gb opening located at 0",
  "gb impact - located at 0.75", "clutch breaks away + (torque)", "clutch locks (slip at
  zero)", ...).

It found the gear 1-2 coast rebounds' cause (docs/observer-model.md, "Known limits"):

    .venv/bin/python bench/trace_case.py --gear 2 --truck default_40t --kind tip_out \\
        --level 1500 --from 0.17 --to 0.27

``--controller baseline|oracle`` runs another controller on the same situation (the
observers run alongside either); ``--case KEY`` traces a run of the results page's suite
instead (``hil bench``; a key is "group/situation/controller", e.g. "mass/tip_out g10
light_15t/baseline"); ``--csv FILE`` writes every cycle of the run, the same columns,
times from the run's start. About a second. Deterministic: the same arguments
print the same table.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import astuple, dataclass, fields, replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ecu.core import Ecu
    from hil.bench.suite import Case
    from hil.metrics import ManoeuvreMetrics
    from plant_sim.plant import Plant

CONTROLLERS = ("observer", "baseline", "oracle")
KINDS = ("tip_in", "tip_out")


@dataclass(frozen=True)
class TraceRow:
    """One ECU cycle: ``*_est`` the ECU's, ``*_true`` the truck's (units as named)."""

    t_s: float
    request_nm: float
    phase: int
    capacity_est_nm: float
    capacity_true_nm: float
    slip_rad_s: float
    clutch_est: int
    clutch_true: int
    fd_est: int
    fd_true: int
    fd_pos_est_mrad: float
    fd_pos_true_mrad: float
    gb_est: int
    gb_true: int
    gb_pos_est_mrad: float
    gb_pos_true_mrad: float
    shaft_torque_est_nm: float
    shaft_torque_true_nm: float
    output_shaft_est_rad_s: float
    output_shaft_true_rad_s: float
    events: str  # what the position observer's switching logic did this cycle, "; "-joined


@dataclass(frozen=True)
class CaseTrace:
    """A traced run: its rows (times from the run's start), the demand step's time, the
    true half-gap (mrad at the pinion) and the run's metrics (``ManoeuvreMetrics``)."""

    rows: list[TraceRow]
    step_s: float
    half_gap_mrad: float
    metrics: ManoeuvreMetrics


def trace(gear: int, truck: str, kind: str, level_nm: float, controller: str) -> CaseTrace:
    """Run the scan situation and record every ECU cycle."""
    from hil.bench.suite import scan_case
    from plant_sim.params import load_truck

    if kind not in KINDS:
        raise ValueError(f"--kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if controller not in CONTROLLERS:
        raise ValueError(
            f"--controller must be one of {', '.join(CONTROLLERS)}, got {controller!r}"
        )
    n_gears = len(load_truck(truck).gearbox.ratios)  # an unknown truck: the loader's error
    if not 1 <= gear <= n_gears:
        raise ValueError(f"--gear must be within 1-{n_gears} for truck {truck!r}, got {gear}")
    return trace_run(scan_case(kind, gear, truck, level_nm, controller))


def trace_run(case: Case) -> CaseTrace:
    """Run ``case`` (its calibration, truck and sensor noise) and record every ECU cycle
    through a probe that only reads."""
    from ecu.model import W1
    from hil.bench.runner import simulate
    from hil.metrics import demand_step_time_s, manoeuvre_metrics

    rows: list[TraceRow] = []

    def probe(cycle: int, ecu: Ecu, plant: Plant) -> None:
        pos = ecu.position
        t = plant.truth()
        rows.append(
            TraceRow(
                t_s=t.t_s,
                request_nm=math.nan,  # the step's outputs: filled in from the run below
                phase=0,
                capacity_est_nm=ecu.actuator.capacity_nm,
                capacity_true_nm=t.clutch_capacity_nm,
                slip_rad_s=t.clutch_slip_rad_s,
                clutch_est=pos.clutch_side,
                clutch_true=t.clutch_mode,
                fd_est=pos.mode,
                fd_true=t.fd_mode,
                fd_pos_est_mrad=pos.position_rad * 1e3,
                fd_pos_true_mrad=t.fd_gap_position_rad * 1e3,
                gb_est=pos.gb_mode,
                gb_true=t.gb_mode,
                gb_pos_est_mrad=pos.gb_position_rad * 1e3,
                gb_pos_true_mrad=t.gb_gap_position_rad * 1e3,
                shaft_torque_est_nm=pos.shaft_torque_nm,
                shaft_torque_true_nm=t.driveshaft_torque_nm,
                output_shaft_est_rad_s=pos.ekf.kf.x.item(W1) * pos.n_fd,
                output_shaft_true_rad_s=t.output_shaft_speed_rad_s,
                events="; ".join(pos.events),
            )
        )

    run = simulate(case, after_step=probe)
    request, phase = run.ecu["ecu_request_nm"], run.ecu["ecu_phase"]
    rows = [
        replace(r, request_nm=float(request[i]), phase=int(phase[i])) for i, r in enumerate(rows)
    ]
    step_s, _ = demand_step_time_s(run)
    half_gap = float(run.ecu["true_half_gap_rad"][0]) * 1e3
    return CaseTrace(rows, step_s, half_gap, manoeuvre_metrics(run))


def _clutch(side: int) -> str:
    return "L" if side == 0 else ("+" if side > 0 else "-")


def _side(side: int) -> str:
    return f"{side:+d}" if side else " 0"


def format_rows(tr: CaseTrace, t0: float, t1: float) -> list[str]:
    """The table's lines for the cycles ``t0``..``t1`` s after the demand step."""
    head = (
        f"{'t s':>6} {'req':>5} ph {'cap':>11} {'slip':>6} clutch {'fd':>5} {'fd pos':>13} "
        f"{'gb':>5} {'gb pos':>13} {'T Nm':>13} {'w_os':>13}  events"
    )
    out = [head]
    for r in tr.rows:
        t = r.t_s - tr.step_s
        if not t0 - 1e-9 <= t <= t1 + 1e-9:
            continue
        clutch = f"{_clutch(r.clutch_est)}/{_clutch(r.clutch_true)}"
        out.append(
            f"{t:6.3f} {r.request_nm:5.0f} {r.phase:2d}"
            f" {r.capacity_est_nm:5.0f}/{r.capacity_true_nm:5.0f} {r.slip_rad_s:6.1f}"
            f"   {clutch} {_side(r.fd_est)}/{_side(r.fd_true)}"
            f" {r.fd_pos_est_mrad:6.1f}/{r.fd_pos_true_mrad:6.1f}"
            f" {_side(r.gb_est)}/{_side(r.gb_true)}"
            f" {r.gb_pos_est_mrad:6.1f}/{r.gb_pos_true_mrad:6.1f}"
            f" {r.shaft_torque_est_nm:6.0f}/{r.shaft_torque_true_nm:6.0f}"
            f" {r.output_shaft_est_rad_s:6.2f}/{r.output_shaft_true_rad_s:6.2f}"
            f"{'  ' + r.events if r.events else ''}"
        )
    return out


def write_csv(tr: CaseTrace, path: str) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow([fl.name for fl in fields(TraceRow)])
        for r in tr.rows:
            w.writerow(astuple(r))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gear", type=int, default=10)
    ap.add_argument("--truck", default="default_40t")
    ap.add_argument("--kind", default="tip_out")
    ap.add_argument("--level", type=float, default=1500.0, help="drive torque, Nm")
    ap.add_argument("--controller", default="observer")
    ap.add_argument("--from", dest="t0", type=float, default=0.0, help="s after the step")
    ap.add_argument("--to", dest="t1", type=float, default=0.5, help="s after the step")
    ap.add_argument("--csv", help="write every cycle of the run to this file")
    ap.add_argument(
        "--case", help="a bench-suite case key instead (the results page's runs; see hil bench)"
    )
    args = ap.parse_args(argv)
    from plant_sim.errors import ConfigError

    try:
        if not args.t0 <= args.t1:
            raise ValueError(f"--from must not be after --to, got {args.t0} > {args.t1}")
        if not 0.0 < args.level <= 3000.0:  # the gear scan's levels (bench/gear_scan.py)
            raise ValueError(f"--level must be within (0, 3000] Nm, got {args.level:g}")
        if args.case:
            from hil.bench.suite import suite_case

            tr = trace_run(suite_case(args.case))
        else:
            tr = trace(args.gear, args.truck, args.kind, args.level, args.controller)
    except (ValueError, OSError, ConfigError) as exc:
        print(f"trace_case: {exc}", file=sys.stderr)
        return 2
    if args.csv:
        write_csv(tr, args.csv)
    m = tr.metrics
    print(
        f"{args.case or f'{args.kind} gear {args.gear} {args.truck} {args.level:g} Nm'}"
        f"{'' if args.case else ', ' + args.controller}: "
        f"p-p {m.pp_torque_nm:.0f} Nm, t90 {m.t90_s:.3f} s, "
        f"position RMS {m.position_rms_fraction:.3f} of the gap, "
        f"hg {tr.half_gap_mrad:.1f} mrad; est/truck per column"
    )
    for line in format_rows(tr, args.t0, args.t1):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
