"""A wrong engine torque report (or mass estimate) in closed loop: the study behind the
results page's "The engine's torque report and the mass estimate" section and
``bench/engine_torque_error.py``.

A real engine reports its torque model's figure (EEC1 actual engine torque SPN 513 and
driver's demand SPN 512), not the crank's: the fuel map a few percent off (a gain), the
friction model a percent or two of the reference torque off (an offset). :func:`study`
runs the 12 acceptance manoeuvres of ``hil bench --quick`` with both reported torques
``gain x true + offset`` (or the vehicle mass estimate off by a factor, or not sent), on
the observer ECU and the baseline alike, and measures what
the ECU learns on ``load_reversals`` under the same error; :func:`gap_samples` how well
the locked-clutch gaps could teach the ECU an offset (docs/ecu.md, "The engine's torque
report, measured").
"""

from __future__ import annotations

import math
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ecu.signals import EcuInputs
    from plant_sim.params import TruckParams

#: label -> (gain, offset Nm) of the reported engine torques, the factor on the vehicle
#: mass estimate (None: not sent, the ECU takes its nominal 40 t), and whether the engine
#: sends the actual torque's eighths of a percent (SPN 4154: 0.125 %, 3 Nm of the default
#: engine's 2400 Nm reference torque; False: SPN 513 alone, 1 %, 24 Nm)
ERRORS: dict[str, tuple[float, float, float | None, bool]] = {
    "none": (1.0, 0.0, 1.0, True),
    "SPN 513 only (1 %)": (1.0, 0.0, 1.0, False),
    "gain -5 %": (0.95, 0.0, 1.0, True),
    "gain +5 %": (1.05, 0.0, 1.0, True),
    "offset -1 %": (1.0, -24.0, 1.0, True),
    "offset +1 %": (1.0, 24.0, 1.0, True),
    "offset -2 %": (1.0, -48.0, 1.0, True),
    "offset +2 %": (1.0, 48.0, 1.0, True),
    "mass -20 %": (1.0, 0.0, 0.8, True),
    "mass +20 %": (1.0, 0.0, 1.2, True),
    "mass not sent": (1.0, 0.0, None, True),
}


@dataclass(frozen=True)
class ReportedInputError:
    """A fault hook for :func:`hil.closed_loop.run_closed_loop`: both EEC1 torques read
    ``gain x true + offset_nm`` (on the torques as decoded: the bus's 0.125 % steps are
    small beside every error here), and the vehicle mass estimate ``mass_factor x true``
    (None: not sent)."""

    gain: float = 1.0
    offset_nm: float = 0.0
    mass_factor: float | None = 1.0

    def _torque(self, value: float | None) -> float | None:
        return None if value is None else value * self.gain + self.offset_nm

    def __call__(self, cycle: int, inputs: EcuInputs) -> EcuInputs:
        m, f = inputs.vehicle_mass_kg, self.mass_factor
        return replace(
            inputs,
            engine_torque_nm=self._torque(inputs.engine_torque_nm),
            demand_torque_nm=self._torque(inputs.demand_torque_nm),
            vehicle_mass_kg=None if m is None or f is None else m * f,
        )


def _hook(error: str) -> ReportedInputError | None:
    gain, offset, mass, _ = ERRORS[error]
    hook = ReportedInputError(gain, offset, mass)
    return None if hook == ReportedInputError() else hook


def _truck(error: str, truck: TruckParams | None) -> TruckParams | None:
    """``truck`` (None: the default truck) with its engine's SPN 4154 as ``error`` has it."""
    from plant_sim.params import TruckParams
    from plant_sim.plant import with_overrides

    if ERRORS[error][3]:
        return truck
    return with_overrides(truck or TruckParams(), engine={"sends_high_resolution_torque": False})


def _run(job: tuple[str, str, str]) -> tuple[float, float, float, float, int]:
    """(p-p Nm, t90 s, position RMS / gap, contact delay cycles, invalid cycles)."""
    from ecu.signals import Fault
    from hil.closed_loop import acceptance_case, run_closed_loop
    from hil.metrics import manoeuvre_metrics, observer_errors

    label, controller, error = job
    case = acceptance_case(label)
    run = run_closed_loop(
        case.scenario,
        controller,  # type: ignore[arg-type]
        truck=_truck(error, case.truck),
        fault=_hook(error),
    )
    m = manoeuvre_metrics(run)
    rms, delay = observer_errors(run) if controller == "observer" else (math.nan, math.nan)
    bad = int(Fault.SIZE_OBSERVER_INVALID | Fault.POSITION_OBSERVER_INVALID)
    invalid = int(np.count_nonzero(run.ecu["ecu_faults"].astype(int) & bad))
    return m.pp_torque_nm, m.t90_s, rms, delay, invalid


def _learn(error: str) -> tuple[float, float]:
    """(λ, engine inertia scale) learned on ``load_reversals`` under ``error``."""
    from hil.closed_loop import run_closed_loop
    from plant_sim.scenario import load_scenario

    run = run_closed_loop(
        load_scenario("load_reversals"), "observer", truck=_truck(error, None), fault=_hook(error)
    )
    lam, je = run.ecu["ecu_compliance_scale"], run.ecu["ecu_engine_inertia_scale"]
    return float(lam[np.isfinite(lam)][-1]), float(je[np.isfinite(je)][-1])


def _gap_samples(job: tuple[str, float]) -> list[tuple[float, float]]:
    """The torque balance b = T̄ - losses - J·a of every cycle the ECU flags as in the gap
    (this cycle and the one before) while the truck's clutch is locked, in one run of
    ``label`` (a manoeuvre, or a scenario's name) with the torques ``offset`` Nm off: the
    engine and the locked upstream inertia are then free of the final drive's torque.
    Each sample twice: from what the ECU receives (the reported torques' trapezoid, the
    engine-speed samples), and from the truck's own engine torque (its mean over the
    cycle) and engine speed, which is the balance's own error alone."""
    from ecu.params import load_params
    from hil.closed_loop import acceptance_case, acceptance_cases, run_closed_loop
    from plant_sim.scenario import load_scenario

    label, offset = job
    quick = {c.label for c in acceptance_cases(quick=True)}
    case = acceptance_case(label) if label in quick else None
    scenario = case.scenario if case is not None else load_scenario(label)
    hook = ReportedInputError(1.0, offset)
    seen: list[tuple[float, float, float]] = []

    def record(cycle: int, inputs: EcuInputs) -> EcuInputs:
        out = hook(cycle, inputs)
        w, t, g = out.engine_speed_rad_s, out.engine_torque_nm, out.gear
        seen.append((math.nan if w is None else w, math.nan if t is None else t, g or 0.0))
        return out

    p = load_params()
    d = p.driveline
    run = run_closed_loop(
        scenario, "observer", truck=None if case is None else case.truck, fault=record
    )
    every = round(p.period_s / run.truck.simulation.dt_s)
    locked = run.trace["clutch_mode"][::every][: len(seen)] == 0
    # the ECU's own gap flag, from a valid position observer (before it starts, the side
    # reads 0 too)
    gap = (run.ecu["ecu_contact_side"] == 0) & (run.ecu["ecu_position_valid"] > 0)
    true_torque = run.trace["engine_torque_nm"]
    true_speed = run.trace["engine_speed_rad_s"]
    out: list[tuple[float, float]] = []
    for k in range(1, len(seen)):
        if not (gap[k] and gap[k - 1] and locked[k] and locked[k - 1]):
            continue
        (w0, t0, _), (w1, t1, g) = seen[k - 1], seen[k]
        n_gb = d.gear_ratios[int(g) - 1]
        j = d.engine_inertia_kgm2 + d.gearbox_input_inertia_kgm2
        j += d.output_side_inertia_kgm2 / n_gb**2
        b_loss = d.engine_viscous_loss_nms_per_rad + d.gearbox_viscous_loss_nms_per_rad
        seen_b = 0.5 * (t0 + t1) - b_loss * 0.5 * (w0 + w1) - j * (w1 - w0) / p.period_s
        cycle = true_torque[(k - 1) * every : k * every + 1]
        v0, v1 = true_speed[(k - 1) * every], true_speed[k * every]
        t_mean = float(np.mean(0.5 * (cycle[1:] + cycle[:-1])))
        truth_b = t_mean - b_loss * 0.5 * (v0 + v1) - j * (v1 - v0) / p.period_s
        out.append((seen_b, truth_b))
    return out


def gap_samples(workers: int = 2, executor: Executor | None = None) -> dict[str, dict[str, float]]:
    """How well the gaps could teach an engine torque offset: for offsets -24, 0, +24 Nm,
    the locked-gap torque balance samples of ``load_reversals`` and of the 12 acceptance
    manoeuvres: ``n``, ``mean`` (Nm: the offset plus the method's own error), ``std``
    (Nm, one sample), ``std_of_mean`` (Nm), and ``truth_mean``, ``truth_std`` (Nm: the
    same balance from the truck's engine torque and speed, with no offset in it: the
    method's own error)."""
    from hil.closed_loop import acceptance_cases

    sets = {"load_reversals": ["load_reversals"]}
    sets["acceptance manoeuvres"] = [c.label for c in acceptance_cases(quick=True)]
    offsets = (-24.0, 0.0, 24.0)
    jobs = [(label, off) for off in offsets for labels in sets.values() for label in labels]
    ex = executor or ProcessPoolExecutor(workers)
    try:
        res = dict(zip(jobs, ex.map(_gap_samples, jobs), strict=True))
    finally:
        if executor is None:
            ex.shutdown()
    out: dict[str, dict[str, float]] = {}
    for name, labels in sets.items():
        for off in offsets:
            both = np.array([x for label in labels for x in res[(label, off)]])
            b, truth = both[:, 0], both[:, 1]
            out[f"{name}, offset {off:+.0f} Nm"] = {
                "n": float(b.size),
                "mean": float(np.mean(b)),
                "std": float(np.std(b)),
                "std_of_mean": float(np.std(b) / math.sqrt(b.size)),
                "truth_mean": float(np.mean(truth)),
                "truth_std": float(np.std(truth)),
            }
    return out


def study(
    errors: list[str] | None = None, workers: int = 2, executor: Executor | None = None
) -> dict[str, dict[str, Any]]:
    """Every error's figures over the quick bench's 12 manoeuvres (keys: see ``--json``)."""
    from hil.closed_loop import acceptance_cases
    from hil.metrics import finite_or_none

    errors = list(ERRORS) if errors is None else errors
    labels = [c.label for c in acceptance_cases(quick=True)]
    jobs = [(label, ctl, e) for e in errors for label in labels for ctl in ("baseline", "observer")]
    ex = executor or ProcessPoolExecutor(workers)
    try:
        learned = dict(zip(errors, ex.map(_learn, errors), strict=True))
        res = dict(zip(jobs, ex.map(_run, jobs), strict=True))
    finally:
        if executor is None:
            ex.shutdown()
    out: dict[str, dict[str, Any]] = {}
    for e in errors:
        cuts, ratios, rms, delays, invalid = [], [], [], [], 0
        for label in labels:
            b_pp, b_t90, _, _, _ = res[(label, "baseline", e)]
            o_pp, o_t90, o_rms, o_delay, o_invalid = res[(label, "observer", e)]
            cuts.append(1.0 - o_pp / b_pp)
            ratios.append(o_t90 / b_t90)
            rms.append(o_rms)
            delays.append(o_delay)
            invalid += o_invalid > 0
        gain, offset, mass, hi_res = ERRORS[e]
        worst = int(np.nanargmax(rms))
        out[e] = {
            "gain": gain,
            "offset_nm": offset,
            "mass_factor": mass,
            "torque_resolution_pct": 0.125 if hi_res else 1.0,
            "cut_median": float(np.median(cuts)),
            "cut_worst": float(min(cuts)),
            "t90_ratio_worst": float(max(ratios)),
            "rms_fraction_worst": float(np.nanmax(rms)),
            "rms_fraction_median": float(np.nanmedian(rms)),
            # None: a true contact the ECU never flagged (within 0.2 s)
            "contact_delay_cycles_worst": finite_or_none(float(max(delays))),
            "invalid_runs": invalid,
            "learned_compliance_scale": learned[e][0],
            "learned_engine_inertia_scale": learned[e][1],
            "worst_rms_case": labels[worst],
        }
    return out
