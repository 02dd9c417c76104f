"""Experiment (not part of the ECU): does the speed data tell the shaft stiffness?

Reproduces the figures in docs/ecu.md ("Stiffness mismatch"): the position
observer's RMS error over ``hil bench --quick``'s 12 acceptance cases, with the
ECU's shafts at the truck's stiffness x ``--ecu-stiffness``, for the ECU as
built (``single``) and for a bank of three position observers at the ECU's
stiffness x 0.9, 1.0 and 1.1, whose output is the member with the lowest
exponentially weighted NIS (clipped) plus a prior for the nominal member.
The ECU's own bank, built from what this found (windows in the unloading, inertia
members too), is ecu.model_bank, off by default: these runs use the ECU as configured,
so with it off (``bench/model_bank.py`` measures it).

    .venv/bin/python bench/stiffness_bank.py --ecu-stiffness 1.0 1.1 0.9
    .venv/bin/python bench/stiffness_bank.py --set position_observer.twist_process_noise_rad=5e-4
    .venv/bin/python bench/stiffness_bank.py --set position_observer.load_process_noise_nm=10
    .venv/bin/python bench/stiffness_bank.py --score settled

``--score settled`` scores the members only in settled contact: both joints in
contact and the clutch locked in every member for more than ``SETTLED_CYCLES``
cycles, and changes the selection only in contact (where the information is,
docs/ecu.md).

``--set`` changes an ECU parameter for every run (the twist and load process-noise
experiments of docs/ecu.md). Prints one line per stiffness and estimator: median and
worst RMS (fraction of the gap) and each case's RMS / worst contact delay (cycles),
for the single observer also its mean NIS over the run (clipped at 100).
About 30 s on 2 cores.
"""

from __future__ import annotations

import argparse
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np

import ecu.core as core
from dbc.arguments import whole_number
from ecu.model import shared_driveline
from ecu.params import EcuParams, load_params
from ecu.position_observer import BacklashPositionObserver
from hil.closed_loop import acceptance_cases, mismatched_ecu, run_closed_loop
from hil.metrics import observer_errors

#: --workers: as hil bench's (1-64 processes; 0 made ProcessPoolExecutor raise)
WORKERS = whole_number(1, 64)

MEMBERS = (0.9, 1.0, 1.1)
FORGET = 0.95
NIS_CLIP = 100.0
PRIOR = 2.0  # NIS units added to every member but the nominal one
SETTLED_CYCLES = 5  # --score settled: cycles of locked contact before a cycle is scored


def scaled(params: EcuParams, factor: float) -> EcuParams:
    return mismatched_ecu(params, stiffness=factor)


class Bank:
    """Three position observers in place of one; attributes come from the selected one."""

    settled_only = False  # --score settled (set per run: pool workers are reused)

    def __init__(self, params: EcuParams) -> None:
        self._quiet = 0  # cycles in a row of locked contact in every member
        self.members = []
        for f in MEMBERS:
            p = scaled(params, f)
            model = shared_driveline(p.driveline, p.period_s)
            self.members.append((f, BacklashPositionObserver(p, model)))
        self.score = [0.0] * len(self.members)
        self.sel = MEMBERS.index(1.0)

    def initialise(self, w1: float, w2: float, wu: float, side: int, alpha: float,
                   twist0: float = 0.0, slip_side: int = 0) -> None:  # fmt: skip
        for f, m in self.members:
            m.initialise(w1, w2, wu, side, alpha, twist0 / f, slip_side)
        self.score = [0.0] * len(self.members)

    def step(self, *args: Any) -> None:
        nominal = self.members[MEMBERS.index(1.0)][1]
        side, was_locked = nominal.mode, nominal.locked
        for _, m in self.members:
            m.step(*args)
        settled = (
            side != 0
            and nominal.mode != 0
            and all(m.locked == was_locked and m.locked for _, m in self.members)
        )
        self._quiet = self._quiet + 1 if settled else 0
        if self.settled_only and self._quiet < SETTLED_CYCLES:
            return
        for i, (_, m) in enumerate(self.members):
            nis = m.ekf.last_nis if math.isfinite(m.ekf.last_nis) else NIS_CLIP
            self.score[i] = FORGET * self.score[i] + min(nis, NIS_CLIP)
        prior = [0.0 if f == 1.0 else PRIOR for f, _ in self.members]
        self.sel = min(range(len(self.members)), key=lambda i: self.score[i] + prior[i])

    def __getattr__(self, name: str) -> Any:
        # only for the position observer's own attributes: copy.deepcopy (the spike
        # guard's clone) builds the bank without __init__ and asks for dunders and for
        # members before they exist, which recursed here
        if name.startswith("__") or name in ("members", "sel"):
            raise AttributeError(name)
        return getattr(self.members[self.sel][1], name)


def _setting(text: str) -> tuple[str, float]:
    """``SECTION.FIELD=VALUE`` as (path, value); a one-line error when malformed."""
    path, eq, value = text.partition("=")
    try:
        if not eq or path.count(".") != 1:
            raise ValueError
        return path, float(value)
    except ValueError:
        raise ValueError(f"--set wants SECTION.FIELD=VALUE, got {text!r}") from None


def with_settings(params: EcuParams, settings: tuple[tuple[str, float], ...]) -> EcuParams:
    for path, value in settings:
        section, name = path.split(".")
        params = replace(params, **{section: replace(getattr(params, section), **{name: value})})
    return params


def _one(
    job: tuple[float, bool, int, tuple[tuple[str, float], ...], bool],
) -> tuple[float, bool, str, float, float, float]:
    factor, bank, index, settings, settled_only = job
    Bank.settled_only = settled_only
    case = acceptance_cases(quick=True)[index]
    original = core.Ecu.__init__

    def init(self: core.Ecu, params: EcuParams, evaluation: Any = None) -> None:
        original(self, params, evaluation)
        self.position = Bank(params)  # type: ignore[assignment]

    nis: list[float] = []
    step = BacklashPositionObserver.step

    def logged(self: BacklashPositionObserver, *args: Any) -> None:
        step(self, *args)
        nis.append(min(self.ekf.last_nis, NIS_CLIP))

    if bank:  # only for this run: pool workers are reused
        core.Ecu.__init__ = init  # type: ignore[method-assign]
    else:
        BacklashPositionObserver.step = logged  # type: ignore[method-assign]
    try:
        params = with_settings(scaled(load_params(), factor), settings)
        run = run_closed_loop(case.scenario, "observer", params=params, truck=case.truck)
    finally:
        core.Ecu.__init__ = original  # type: ignore[method-assign]
        BacklashPositionObserver.step = step  # type: ignore[method-assign]
    rms, delay = observer_errors(run)
    return factor, bank, case.label, rms, delay, float(np.mean(nis)) if nis else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ecu-stiffness", type=float, nargs="+", default=[1.0, 1.1, 0.9])
    ap.add_argument("--workers", type=WORKERS, default=2, help="worker processes, 1-64")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    ap.add_argument(
        "--score", choices=("all", "settled"), default="all", help="which cycles the bank scores"
    )
    args = ap.parse_args()
    from ecu.errors import ConfigError
    from hil.bench.suite import apply_ecu_sets

    try:  # every ECU it would run, an error before any run
        settings = tuple(_setting(item) for item in args.set)
        apply_ecu_sets(load_params(), settings)  # its names
        for f in args.ecu_stiffness:
            try:
                with_settings(scaled(load_params(), f), settings)
            except ConfigError as e:
                raise ConfigError(f"--ecu-stiffness {f:g} with the --set values: {e}") from None
    except (ValueError, ConfigError) as e:
        ap.error(str(e))
    n = len(acceptance_cases(quick=True))
    jobs = [
        (f, b, i, settings, args.score == "settled")
        for f in args.ecu_stiffness
        for b in (False, True)
        for i in range(n)
    ]
    with ProcessPoolExecutor(args.workers) as ex:
        res = list(ex.map(_one, jobs))
    for f in args.ecu_stiffness:
        for b in (False, True):
            rows = [r for r in res if r[0] == f and r[1] == b]
            rms = [r[3] for r in rows]
            cases = " ".join(
                f"[{r[2]}: {r[3]:.2f}/{r[4]:.1f}" + ("" if b else f" NIS {r[5]:.2f}") + "]"
                for r in rows
            )
            print(
                f"ECU stiffness x{f:g} {'bank  ' if b else 'single'} RMS median "
                f"{np.median(rms):.3f} worst {max(rms):.3f} {cases}"
            )


if __name__ == "__main__":
    main()
