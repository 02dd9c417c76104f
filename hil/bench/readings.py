"""The engineering reading of each missed target, computed from the results.

Every sentence here is built from measured numbers (or from the bound applied
to the ECU's own calibration), so the reading stays true when the ECU changes
and the page is regenerated; where the cause is a hypothesis the text says so.
"""

from __future__ import annotations

import math
import os
import statistics
from collections.abc import Callable, Sequence

from hil.bench.aggregate import manoeuvre_values, select, stat
from hil.bench.bound import two_inertia_bound
from hil.bench.runner import RunResult
from hil.bench.system import Figure
from hil.bench.targets import ACCEPTANCE_GROUPS, Target
from plant_sim.params import load_truck


def _med(values: Sequence[float]) -> float:
    vals = [v for v in values if math.isfinite(v)]
    return statistics.median(vals) if vals else math.nan


def _impact_floor(gear: int, torque_nm: float) -> float:
    """Impact speed (rad/s, pinion) of a full-gap push at a constant clutch torque from rest."""
    b = two_inertia_bound(load_truck("default_40t"), gear, direction=1, clutch_torque_nm=torque_nm)
    return b.impact_speed_range()[1]


def _soft_time_ms(gear: int, v: float) -> float:
    b = two_inertia_bound(load_truck("default_40t"), gear, direction=1)
    return 1e3 * b.min_time_s(v)


def _crossing_law() -> tuple[float, float]:
    from hil.bench.bound import crossing_law_torques

    return crossing_law_torques()


def _coast_gap_torque() -> float:
    """The crossing law's torque in a tip-out's gap (docs/ecu.md, "Coast gap torque")."""
    from hil.bench.bound import crossing_law

    return crossing_law().coast_gap_torque_nm


def _high_gear_crossing() -> tuple[float, float]:
    """The crossing law's torque in a high gear's tip-in and the largest total ratio it
    applies at (docs/ecu.md, "High-gear tip-in crossing torque")."""
    from hil.bench.bound import crossing_law

    law = crossing_law()
    return law.high_gear_crossing_torque_nm, law.high_gear_crossing_max_total_ratio


def _peak_clutch_in_gap(results: Sequence[RunResult], controller: str) -> float:
    return _med(
        [
            x.peak_clutch_torque_nm
            for r in select(results, controller=controller, groups=ACCEPTANCE_GROUPS)
            for x in r.crossings
            if x.commanded
        ]
    )


def pp_cut(suite: Sequence[RunResult]) -> str:
    g = ACCEPTANCE_GROUPS
    v_obs = stat(
        manoeuvre_values(select(suite, controller="observer", groups=g), "impact_speed_rad_s")
    )
    v_base = stat(
        manoeuvre_values(select(suite, controller="baseline", groups=g), "impact_speed_rad_s")
    )
    c_min, c_max = _crossing_law()
    hg_torque, hg_ratio = _high_gear_crossing()
    peak = _peak_clutch_in_gap(suite, "observer")
    floor10 = _impact_floor(10, c_min)
    floor4 = _impact_floor(4, c_min)
    by_gear: dict[int, list[float]] = {}
    pairs: dict[str, dict[str, RunResult]] = {}
    for r in select(suite, groups=g):
        pairs.setdefault(r.case.situation, {})[r.case.controller] = r
    for pair in pairs.values():
        if "observer" in pair and "baseline" in pair:
            a = pair["observer"].manoeuvres[0]["pp_torque_nm"]
            b = pair["baseline"].manoeuvres[0]["pp_torque_nm"]
            if math.isfinite(a) and math.isfinite(b) and b > 0:
                by_gear.setdefault(pair["observer"].case.manoeuvre.gear, []).append(1 - a / b)
    gear_text = ", ".join(
        f"gear {k}: {100 * min(v):.0f}..{100 * max(v):.0f} %" for k, v in sorted(by_gear.items())
    )
    bound = _med(
        [
            x.duration_s / x.bound_full_s
            for r in select(suite, groups=g)
            for x in r.crossings
            if x.commanded and math.isfinite(x.bound_full_s) and x.bound_full_s > 0
        ]
    )
    if v_obs.median >= 0.9 * v_base.median:
        where = (
            f"The observer does not land softer than the baseline (median impact speed "
            f"{v_obs.median:.2f} against {v_base.median:.2f} rad/s), so its cut comes from what "
            "happens after contact (its slip-controlled hand-back instead of the baseline's fast "
            "ramp), not from the crossing."
        )
    else:
        where = (
            f"The observer lands softer (median impact speed {v_obs.median:.2f} against "
            f"{v_base.median:.2f} rad/s), but not soft enough."
        )
    fell_back = [
        r.case.situation
        for r in select(suite, controller="observer", groups=g)
        if r.manoeuvres and r.manoeuvres[0].get("baseline_mode_s", 0.0) > 0.1
    ]
    if fell_back:
        where += (
            f" In {len(fell_back)} situations the observer ECU ran on its baseline fallback "
            f"(observers not valid), so it could not do better there: {', '.join(fell_back)}."
        )
    obs_x = [
        x
        for r in select(suite, controller="observer", groups=g)
        for x in r.crossings
        if x.commanded
    ]
    locked = _med([x.locked_fraction for x in obs_x])
    cap_entry = _med([x.capacity_at_entry_nm for x in obs_x])
    late = sum(1 for x in obs_x if x.capacity_at_entry_nm > 2.0 * c_max)
    authority = ""
    if obs_x:
        authority = (
            f" When the gap opened the observer's clutch capacity was already down to "
            f"{cap_entry:.0f} Nm (median; above twice the law's {c_max:.0f} Nm cap in only "
            f"{late} of {len(obs_x)} commanded crossings), and the clutch stayed stuck for a "
            f"median {100 * locked:.0f} % of the time in the gap only because the light gap side "
            "needs less than that to follow the engine. So the crossing is pushed by at most that "
            "capacity, already near the law's level — and that is already too much for a soft "
            "landing."
        )
        if late > len(obs_x) / 2:
            authority = (
                f" In {late} of {len(obs_x)} commanded crossings the capacity was still above "
                f"twice the law's {c_max:.0f} Nm cap when the gap opened (median {cap_entry:.0f} "
                "Nm): the actuator (10 ms dead time, 30 ms lag, after a 10 ms ECU cycle) had "
                "not come down yet, so the law had no authority over the crossing."
            )
    return (
        f"Cut per gear (min..max over directions and masses): {gear_text}. {where}{authority} "
        f"Commanded crossings take a median {bound:.2f}× the physically least time for their "
        f"impact speed: fast and hard. The bound prices a soft landing: 0.5 rad/s costs "
        f"≥{_soft_time_ms(10, 0.5):.0f} ms in the gap (gear 10) and needs the clutch torque near "
        f"zero over the last part of the gap, whereas the crossing law's minimum torque of "
        f"{c_min:.0f} Nm (clamp [{c_min:.0f}, {c_max:.0f}] Nm, {hg_torque:.0f} Nm in a tip-in's "
        f"crossing at total ratios up to {hg_ratio:g}, where the clutch stays stuck: docs/ecu.md, "
        '"High-gear tip-in crossing torque"; median peak clutch torque in the '
        f"gap {peak:.0f} Nm) alone pushes the light gap side (J1) to ≈{floor10:.1f} rad/s at "
        f"contact in gear 10 ({floor4:.1f} in gear 4). What would close the gap: a law shaped "
        "like the bound — push, then release to ~0 Nm at a switching point from α̂ and θ̂b — "
        "instead of a minimum torque held to contact (the tip-outs' gaps already hold the "
        f"request at {_coast_gap_torque():.0f} Nm where the clutch does not brake the crossing: "
        'docs/ecu.md, "Coast gap torque"); where the capacity cannot come down in '
        "time, authority before the gap opens: an engine torque request (TSC1; measured in "
        'docs/ecu.md, "An engine torque request, measured": it lifts the high-gear tip-ins, '
        "not the tip-outs inside the t90 box), or a clutch in micro-slip while coasting "
        '(measured there too, "Why the cut target is out of reach": it lifts the gear 13 '
        "tip-ins at a cost in t90 and in the position observer's engine-speed measurement)."
    )


def t90(suite: Sequence[RunResult]) -> str:
    rows = []
    pairs: dict[str, dict[str, RunResult]] = {}
    for r in select(suite, groups=ACCEPTANCE_GROUPS):
        pairs.setdefault(r.case.situation, {})[r.case.controller] = r
    for sit, pair in pairs.items():
        if "observer" in pair and "baseline" in pair:
            o, b = pair["observer"].manoeuvres[0], pair["baseline"].manoeuvres[0]
            if (
                math.isfinite(o["t90_s"])
                and math.isfinite(b["t90_s"])
                and o["t90_s"] > 1.1 * b["t90_s"]
            ):
                rows.append(
                    f"{sit} ({1e3 * o['t90_s']:.0f} vs {1e3 * b['t90_s']:.0f} ms, hand-back "
                    f"{1e3 * o.get('handback_phase_s', math.nan):.0f} ms)"
                )
    handback = [
        (o.get("handback_phase_s", math.nan), o["t90_s"])
        for r in select(suite, controller="observer", groups=ACCEPTANCE_GROUPS)
        for o in r.manoeuvres[:1]
    ]
    dominated = sum(1 for h, t in handback if math.isfinite(h) and math.isfinite(t) and h > 0.5 * t)
    longer = (
        f"Longer than +10 % in {len(rows)} situations: {'; '.join(rows)}."
        if rows
        else "No situation takes more than +10 %."
    )
    return (
        f"{longer} In {dominated} of {len(handback)} observer manoeuvres the hand-back phase "
        "(slip-controlled lock-up) lasts more than half of t90: the clutch absorbs the "
        "engine's flare before the full torque reaches the wheels, where the baseline's fast "
        "ramp closes the clutch at once (and pays in oscillation). In the low gears (the "
        "slipping driveline's mode 0.12 s or slower: gears 1-7 at 40 t) the hand-back is "
        "shaped on that mode (two pushes half a period apart, then the lock torque: "
        'docs/ecu.md, "Shaped hand-back"), which brings t90 to the baseline\'s and keeps the '
        "ramp's cut; a faster constant rate is no fix (the hand-back sweep below, ramp only, "
        "trades the cut for t90 one for one in gear 4)."
    )


def _observer_runs(suite: Sequence[RunResult]) -> list[RunResult]:
    from hil.bench.targets import _observer_runs as runs

    return runs(suite)


def position_rms(suite: Sequence[RunResult]) -> str:
    runs = _observer_runs(suite)
    by_dir: dict[str, list[float]] = {"tip_in": [], "tip_out": []}
    for r in runs:
        if r.case.manoeuvre.kind in by_dir:
            by_dir[r.case.manoeuvre.kind].append(r.manoeuvres[0]["position_rms_fraction"])
    # the half-gap the position observer used in the commanded crossings (nominal until
    # the size observer is valid), not the size estimate after the contact
    size_err = _med(
        [
            c.half_gap_in_use_error
            for r in runs
            for c in r.crossings
            if c.commanded and math.isfinite(c.half_gap_in_use_error)
        ]
    )
    worst = sorted(
        (
            (r.manoeuvres[0]["position_rms_fraction"], r.case.situation)
            for r in runs
            if math.isfinite(r.manoeuvres[0]["position_rms_fraction"])
        ),
        reverse=True,
    )[:4]
    text = (
        f"Median RMS error {100 * _med(by_dir['tip_in']):.0f} % of the gap on tip-ins and "
        f"{100 * _med(by_dir['tip_out']):.0f} % on tip-outs; worst: "
        + "; ".join(f"{sit} {100 * v:.0f} %" for v, sit in worst)
        + "."
    )
    text += _bank_note(suite)
    if size_err > 0.10:
        return text + (
            f" The position observer pins contact at ±α̂, so a size error is a position error: "
            f"in these crossings the α̂ in use is off by {100 * size_err:.0f} % (median); the "
            "position cannot meet 10 % while α̂ is that far off."
        )
    return text + (
        f" The size is not the cause (the α̂ in use within {100 * size_err:.0f} % of the truth "
        "in these crossings, median): the error builds up inside the crossing itself, worst "
        "on tip-outs (see the tip-out trace below)."
    )


def _bank_note(suite: Sequence[RunResult]) -> str:
    """The ±10 % mismatch situations again with the model bank on (group ``bank``)."""
    bank = [
        (r.manoeuvres[0]["position_rms_fraction"], r.case.situation)
        for r in select(suite, controller="observer", groups=["bank"])
        if math.isfinite(r.manoeuvres[0].get("position_rms_fraction", math.nan))
    ]
    plain = [
        r.manoeuvres[0]["position_rms_fraction"]
        for r in select(suite, controller="observer", groups=["mismatch"])
        if any(w in r.case.situation for w in ("stiffness", "inertia"))
        and math.isfinite(r.manoeuvres[0].get("position_rms_fraction", math.nan))
    ]
    if not bank or not plain:
        return ""
    worst, sit = max(bank)
    return (
        " With the model bank on (position_observer.model_bank, off in the calibration: "
        'docs/ecu.md, "Model bank") the ±10 % stiffness and inertia '
        f"situations read {100 * _med([v for v, _ in bank]):.1f} % median, "
        f"{100 * worst:.1f} % worst ({sit.removesuffix(', model bank on')}), against "
        f"{100 * _med(plain):.1f} / {100 * max(plain):.1f} % with it off."
    )


def contact_delay(suite: Sequence[RunResult]) -> str:
    runs = _observer_runs(suite)
    delays = [(r.manoeuvres[0]["contact_delay_cycles"], r) for r in runs]
    never = [r for d, r in delays if math.isinf(d)]
    late = sorted(
        [(d, r) for d, r in delays if math.isfinite(d) and d > 1.0],
        key=lambda x: -x[0],
    )
    within = sum(1 for d, _ in delays if math.isfinite(d) and d <= 1.0)
    text = f"{within} of {len(runs)} runs flag every true contact within one cycle."
    if late:
        text += " Late: " + "; ".join(
            f"{r.case.situation} {d:.1f} cycles"
            f"{' (run with rebounds)' if any(not x.commanded for x in r.crossings) else ''}"
            for d, r in late[:4]
        )
        text += "."
    if never:
        with_rebounds = sum(1 for r in never if any(not x.commanded for x in r.crossings))
        text += (
            f" In {len(never)} runs a true contact was never flagged within 0.2 s (∞), "
            f"{with_rebounds} of them with rebounds."
        )
    text += (
        " The delay counts every true contact, rebounds included: a re-contact after the "
        "teeth bounce apart can be shorter than the observer's gap/contact decision at 10 ms."
    )
    return text


def _convention_hint(errors: Sequence[float]) -> str:
    """α̂ ≈ 2α (or α/2) over most contacts points at a whole-gap / half-gap mix-up."""
    tail = [e for e in errors[2:] if math.isfinite(e)]
    if tail and abs(_med(tail) - 1.0) < 0.12:
        return (
            f" The estimate sits at ≈{1 + _med(tail):.2f}× the true half-gap: that is what a "
            "whole-gap estimate compared with a half-gap truth looks like, so check the "
            "convention of `EcuOutputs.fd_half_gap_estimate_rad` (half-gap at the pinion, "
            "like the plant's truth) before tuning the filter."
        )
    return ""


def size_after_5(suite: Sequence[RunResult]) -> str:
    rev = [
        r
        for r in select(suite, controller="observer", groups=["reversals"])
        if r.case.situation == "load_reversals"
    ]
    if not rev or not rev[0].size_errors:
        return "The load_reversals run produced no size estimates."
    errs = rev[0].size_errors
    hint = _convention_hint(errs)
    text = f"The error after each contact runs {', '.join(f'{100 * e:.0f}' for e in errs[:10])} %"
    spread = max(errs[2:10]) - min(errs[2:10]) if len(errs) > 3 else math.inf
    if spread < 0.2:
        text += ": it settles at a bias rather than converging (noise would average out)."
    else:
        text += "."
    if hint:
        return text + hint
    return text + (
        " The offsets o+ and o- contain the shaft twist at the moment each is learnt; an error "
        "in the twist model (lumped stiffness or damping, the propeller-shaft compliance the "
        "reduced model lumps in) enters o+ - o- directly — a hypothesis to check against the "
        "size observer's offset traces."
    )


def size_reconverge(suite: Sequence[RunResult]) -> str:
    wear = [
        r
        for r in select(suite, controller="observer", groups=["reversals"])
        if r.case.situation == "wear_step"
    ]
    if not wear or not wear[0].size_errors:
        return "The wear_step run produced no size estimates."
    errs = list(wear[0].size_errors)
    text = f"Errors after each contact: {', '.join(f'{100 * e:.0f}' for e in errs)} %."
    before = errs[:10]
    if before and max(before[2:] or before) > 0.05:
        return text + (
            " The estimate is not within 5 % even before the step, so re-convergence cannot "
            "be judged yet." + _convention_hint(before)
        )
    after = [e for e in errs[10:] if math.isfinite(e)]
    if after and max(after) - min(after) < 0.05:
        text += (
            f" The estimate was within 5 % before the step and then barely moves "
            f"({100 * after[0]:.0f} → {100 * after[-1]:.0f} % over {len(after)} contacts): "
            "the offsets do not see the larger gap. Check the odometry the offsets are "
            "measured against (docs/observer-model.md, size observer): an odometry anchored "
            "at ±α̂ in contact returns 2α̂ whatever the truth."
        )
    return text


def size_wrong_start(suite: Sequence[RunResult]) -> str:
    from hil.bench.suite import WORN_REVERSALS

    worn = [
        r
        for r in select(suite, controller="observer", groups=["reversals"])
        if r.case.situation == WORN_REVERSALS
    ]
    if not worn or not worn[0].size_errors:
        return "The worn-truck load_reversals run produced no size estimates."
    errs = worn[0].size_errors
    text = f"Errors after each contact: {', '.join(f'{100 * e:.0f}' for e in errs)} %."
    if max(errs) - min(errs) < 0.05 and min(errs) > 0.2:
        text += (
            " The estimate stays near the nominal start (a 50 % larger gap reads ~33 % "
            "low): the offsets do not see the travel past α̂."
        )
    return text


def _load_note() -> str:
    try:
        one, five, _ = os.getloadavg()
    except OSError:
        return ""
    return (
        f" The machine was shared while the bench ran (load average {one:.1f} / {five:.1f} "
        f"over 1 / 5 min on {os.cpu_count()} cores): timing figures measure the contention as much "
        "as the code."
    )


def ecu_step(figures: Sequence[Figure]) -> str:
    f = next((f for f in figures if f.name == "ECU step cost"), None)
    if f is None or not f.values:
        return "Not measured."
    med = float(f.values.get("median_us") or math.nan)
    p99 = float(f.values.get("p99_us") or math.nan)
    parts = []
    if med > 100.0:
        parts.append(f"The median is {100 * (med / 100.0 - 1):.0f} % over the 100 µs target")
    if p99 > 300.0:
        parts.append(f"the p99 is {p99 / med:.0f}× the median (a long tail, not a slow step)")
    text = "; ".join(parts) + "."
    return (
        text[0].upper()
        + text[1:]
        + _load_note()
        + _per_plant_step(figures, med)
        + " Re-measure on an idle machine with `ecu bench`."
    )


def _per_plant_step(figures: Sequence[Figure], ecu_median_us: float) -> str:
    """The ECU step in plant steps of the same bench: a within-run ratio that a slower or
    busier machine leaves nearly unchanged, so a slow page tells a slow machine from a
    slow step (docs/ecu.md's step-cost row has the ratios of earlier pages)."""
    f = next((f for f in figures if f.name.startswith("plant speed")), None)
    plant_us = float((f.values.get("us_per_step_median") if f and f.values else None) or 0.0)
    if not (plant_us > 0.0 and math.isfinite(ecu_median_us)):
        return ""
    return (
        f" In the same bench the plant's open-loop 1 ms step took {plant_us:.1f} µs: the ECU "
        f"step costs {ecu_median_us / plant_us:.2f} plant steps, a ratio that a slower or "
        "busier machine leaves nearly unchanged (docs/ecu.md, step-cost row)."
    )


def plant_speed(figures: Sequence[Figure]) -> str:
    return (
        "The plant's own bench read 66-68× real time in idle minutes of the seventeenth session "
        "(docs/plant.md, Speed)." + _load_note()
    )


def jitter(figures: Sequence[Figure]) -> str:
    from hil.bench.system import REPO_ROOT, jitter_table

    f = next((f for f in figures if f.name == "real-time loop jitter"), None)
    if f is None:
        return ""
    doc = REPO_ROOT / "docs" / "runtime.md"
    rows = jitter_table(doc.read_text(encoding="utf-8")) if doc.exists() else []
    shares = []
    for r in rows:
        over, cycles = r.get("overruns"), r.get("cycles")
        if over is not None and cycles:
            shares.append(100 * over / cycles)
    missing = " ".join(f"{n[0].upper()}{n[1:]}." for n in f.notes)
    share = (
        f"The overruns are {min(shares):.2f}-{max(shares):.2f} % of the cycles." if shares else ""
    )
    context = (
        "These are the runtime's own 10-minute runs on this 2-core VM (this bench does not "
        "repeat them). With SCHED_FIFO the jitter half of the target is met with a wide "
        "margin; the zero-overrun half is not, idle or loaded. docs/runtime.md attributes the "
        "few 20-70 ms stalls to the hypervisor (steal time outside the guest, which no "
        "priority inside it can prevent; the loop's own work is well under 1 ms at p99) and "
        "asks for a repeat on the bare-metal gateway PC before the target is called met or "
        "missed."
    )
    return " ".join(x for x in (share, missing, context) if x)


def size_robust(results: Sequence[RunResult]) -> str:
    base: dict[str, float] = {}
    obs: dict[str, dict[float, float]] = {}
    for r in results:
        if r.case.group != "sweep:size" or not r.manoeuvres:
            continue
        pp = r.manoeuvres[0].get("pp_torque_nm", math.nan)
        if r.case.controller == "baseline":
            base[r.case.situation.replace(" reference", "")] = pp
        elif r.case.controller == "observer":
            sit = r.case.situation.rsplit(" size", 1)[0]
            obs.setdefault(sit, {})[r.case.tag("size_error")] = pp
    parts = []
    for sit, by_err in obs.items():
        b = base.get(sit, math.nan)
        within = {e: v for e, v in by_err.items() if abs(e) <= 0.3 + 1e-9}
        worst_e = max(within, key=lambda e: within[e])
        if within[worst_e] >= b:
            exact = by_err.get(0.0, math.nan)
            cause = (
                "even with the exact size"
                if exact >= b
                else f"at {100 * worst_e:+.0f} % size error"
            )
            fallback = max(
                (
                    r.manoeuvres[0].get("baseline_mode_s", 0.0)
                    for r in results
                    if r.case.group == "sweep:size"
                    and r.case.controller == "observer"
                    and r.case.situation.startswith(sit + " size")
                    and r.manoeuvres
                ),
                default=0.0,
            )
            note = (
                f"; the observer ECU ran up to {fallback:.2f} s in its baseline fallback"
                if fallback > 0
                else ""
            )
            parts.append(
                f"{sit}: observer {within[worst_e] / 1e3:.1f} kNm vs baseline {b / 1e3:.1f} kNm "
                f"({cause}; exact size {exact / 1e3:.1f} kNm{note})"
            )
    if not parts:
        return ""
    return (
        "Not beaten in: " + "; ".join(parts) + ". Where the observer does not beat the baseline "
        "even with the exact size, the size estimate is not the cause: the situation itself is "
        "a draw between the two laws (see its trace in the suite)."
    )


READINGS: dict[str, Callable[..., str]] = {
    "size_robust": size_robust,
    "pp_cut": pp_cut,
    "t90": t90,
    "position_rms": position_rms,
    "contact_delay": contact_delay,
    "size_after_5": size_after_5,
    "size_reconverge": size_reconverge,
    "size_wrong_start": size_wrong_start,
}
FIGURE_READINGS: dict[str, Callable[[Sequence[Figure]], str]] = {
    "ECU step cost": ecu_step,
    "plant speed (open loop, 1 ms steps)": plant_speed,
    "real-time loop jitter": jitter,
}


def reading(
    target: Target,
    suite: Sequence[RunResult],
    figures: Sequence[Figure],
    sweeps: Sequence[RunResult] = (),
) -> str:
    """The engineering reading of a missed target ('' if there is none to give)."""
    try:
        if target.key == "size_robust":
            return size_robust(sweeps)
        if target.key in READINGS:
            return READINGS[target.key](suite)
        if target.key in FIGURE_READINGS:
            return FIGURE_READINGS[target.key](figures)
    except Exception as err:  # a reading must never stop the page
        return f"(reading failed: {type(err).__name__}: {err})"
    return ""
