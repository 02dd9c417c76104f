"""A bank of position observers on other shaft stiffnesses and engine inertias, run only
where the speeds tell them apart.

A cold ECU's shaft stiffness and engine inertia can each be 10 % off the truck's. In
settled contact that costs nothing (the gap is closed), but on a tip-out the shafts
unload from a twist T/k̂ and through inertias that are off, so the estimated shaft torque
reaches zero early or late and the gap position is a fifth of the gap off in gear 10
(docs/ecu.md, "Stiffness mismatch"). The speeds carry the model error while the torque
changes in locked contact (the unloading before an opening): there a filter on the wrong
model predicts the speeds worse. The two errors look alike there (the torque the twist
carries is n·T_e − J·ω̇, so a wrong J reads as a wrong k), so the bank varies both: a
bank on the stiffness alone picks a wrong stiffness for a wrong inertia (docs/ecu.md,
"Model bank").

When the shafts start to wind or unwind in locked contact, the observer the ECU runs is
cloned into one member per (``model_bank_stiffness_factors[i]``,
``model_bank_inertia_factors[i]``): shafts that many times as stiff (the twist rescaled
so that the shaft torque k·s carries over, :meth:`BacklashPositionObserver.adopt_model`)
and the engine inertia that many times the adopted one. Every member then runs on the
same inputs, each a whole, self-consistent filter. In locked contact in every member,
once that has lasted ``model_bank_settled_cycles``, each member's NIS (clipped at
:data:`NIS_CLIP`) goes into an exponentially weighted score (forgetting
``model_bank_forgetting``), and the ECU runs on the member with the lowest score; the
members other than the original pay ``model_bank_prior_nis`` (NIS units) as a prior.
The window closes when the selected member has been in settled contact
(:meth:`BacklashPositionObserver.settled`, both meshes closed) for
``model_bank_end_cycles``, or after ``model_bank_max_cycles``; the selected member is
then the ECU's observer and the others are dropped. A new window needs the shafts
settled in locked contact first (an oscillation that never settles, the gear 4
shuffles, keeps one window, not a chain of them).

Outside a window the bank costs a few comparisons; opening one clones the observer
(~0.2 ms a member) and each cycle in it steps every member. What the bank chose is kept
until the size observer's compliance λ or the engine inertia estimator's J_e is known
well enough to adopt (:class:`ecu.core.Ecu`, in settled contact, never inside a window).

Off (``position_observer.model_bank = false``, the default) the bank never opens: the
ECU is the single observer, bit for bit. On, a window's five filters take the step's
p99 to 270-400 µs on these machines (target 300 µs), and what it buys on the acceptance
manoeuvres it buys only in part on the results page's suite, and not on every noise
realisation (a 10 % lighter engine and 10 % softer shafts fit a six-cycle unloading
alike), which is why it is off (docs/ecu.md, "Model bank").
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any, Final

import numpy as np

from ecu.kalman import GuardedEkf
from ecu.model import ReducedDriveline
from ecu.params import FilterGuards, PositionObserverParams
from ecu.position_observer import GAP, BacklashPositionObserver

#: a member's NIS enters its score clipped here: one outlier cycle must not decide
NIS_CLIP: Final = 100.0


def _closed(m: BacklashPositionObserver) -> bool:
    return m.mode != GAP and m.gb_mode != GAP


def clone(obs: BacklashPositionObserver) -> BacklashPositionObserver:
    """A deep copy of ``obs`` that shares what never changes in place (parameters, the
    model and its matrix caches) and starts its own cache of the model's speed rows
    empty. ~0.2 ms here (the bank makes its members once, one a settled cycle).

    Its filter is built new and filled by :func:`copy_into`, not deep-copied: a deep copy
    reads the running filter's ``__dict__``, and in CPython 3.11 that leaves every later
    attribute access of that filter slower (:data:`FILTER_ATTRIBUTES`; the ECU's
    step +3-4 µs for the rest of the run after one clone, measured on load_reversals)."""
    ekf = GuardedEkf(obs.ekf.dim_x, obs.ekf.guards)
    memo: dict[int, Any] = {
        id(obs.params): obs.params,
        id(obs.p): obs.p,
        id(obs.model): obs.model,
        id(obs.ekf): ekf,
        id(obs._mean_cache): {},
    }
    twin: BacklashPositionObserver = copy.deepcopy(obs, memo)
    copy_into(twin, obs)
    return twin


#: a filter's attribute names, read off a throwaway one (every one is set in its
#: ``__init__``): a state copy reads a running filter by these names, never through
#: ``vars()``. In CPython 3.11 an instance's attributes live in a compact array until its
#: ``__dict__`` is asked for, which turns them into a plain dict for good, every access
#: after it slower (one ``vars()`` of the ECU's filter: +3-4 µs an ECU step from then on,
#: measured on load_reversals; a deep copy reads ``__dict__`` too)
FILTER_ATTRIBUTES: Final = tuple(vars(GuardedEkf(1, FilterGuards())))

# what a state copy leaves alone: shared configuration, the model (a member keeps its
# own), and the caches and scratch buffers the destination keeps its own of (each is
# refilled before it is read)
_KEEP: Final = frozenset(
    {"params", "p", "model", "_mean_cache", "guards", "_masks", "_work", "_g", "_gates", "kf"}
)


def _fresh(value: Any) -> Any:
    """Arrays and lists as fresh copies: never written into the destination's arrays,
    which may be references to shared ones (a filter's F is its model's cached matrix),
    and never a list the two then share (the observer's events: each step clears and
    refills its own)."""
    return value.copy() if type(value) is np.ndarray or type(value) is list else value


def _state_of(src: BacklashPositionObserver) -> dict[str, Any]:
    """The observer's attributes but :data:`_KEEP` (:func:`_fresh`). ``vars()`` is safe
    here: with its 60-odd attributes the observer's are a plain dict from the start
    (CPython 3.11 keeps at most 30 in its compact form), unlike its filter's."""
    return {k: _fresh(v) for k, v in vars(src).items() if k not in _KEEP}


def _filter_state_of(src: GuardedEkf) -> dict[str, Any]:
    """The filter's attributes but :data:`_KEEP` (:func:`_fresh`), read by name."""
    return {k: _fresh(getattr(src, k)) for k in FILTER_ATTRIBUTES if k not in _KEEP}


def copy_into(dst: BacklashPositionObserver, src: BacklashPositionObserver) -> None:
    """Make ``dst`` (a clone of an observer like ``src``) hold ``src``'s state: its
    modes, flags and numbers, its arrays copied, its filter's (the guards' counters, x
    and P; filterpy's other members are references each predict and update sets), and
    its odometry references. What :func:`clone` would give, for a fraction of the time;
    ``dst`` keeps its model (the caller adopts the one it is to run on)."""
    refs = dst._odo_last, dst._odo_settled, dst._odo_float
    ekf = dst.ekf
    vars(dst).update(_state_of(src))
    dst.ekf = ekf
    dst._odo_last, dst._odo_settled, dst._odo_float = refs
    for name, value in _filter_state_of(src.ekf).items():
        setattr(ekf, name, value)
    kf, skf = ekf.kf, src.ekf.kf
    kf.x, kf.P = skf.x.copy(), skf.P.copy()
    kf.x_prior, kf.P_prior = ekf._x_prior, kf.P  # as the guarded predict leaves them
    for mine, theirs in zip(refs, (src._odo_last, src._odo_settled, src._odo_float), strict=True):
        mine.copy_from(theirs)


class ModelBank:
    """Opens, scores and closes the windows; :meth:`step` says which observer to run.

    ``model_for(compliance_scale, engine_inertia_scale)`` gives the reduced model for
    shafts that compliant (λ = true twist / nominal model twist) and that engine inertia
    (× nominal). The bank never builds observers of its own: it clones the one given,
    one member a settled cycle until it has one per factor pair (its pool), and at each
    window copies that observer's state into them.
    """

    def __init__(
        self,
        params: PositionObserverParams,
        model_for: Callable[[float, float], ReducedDriveline],
    ) -> None:
        pairs = zip(
            params.model_bank_stiffness_factors, params.model_bank_inertia_factors, strict=True
        )
        self._factors = tuple(pairs) if params.model_bank else ()
        self._prior = params.model_bank_prior_nis
        self._forget = params.model_bank_forgetting
        self._settled_cycles = params.model_bank_settled_cycles
        self._end_cycles = params.model_bank_end_cycles
        self._max_cycles = params.model_bank_max_cycles
        self._model_for = model_for
        # the grid of models, relative to the anchor (the adopted compliance λ and engine
        # inertia, :meth:`anchor_at`): the anchor itself, then one point per factor pair
        self._grid = ((1.0, 1.0), *((1.0 / f, g) for f, g in self._factors))
        self._anchor: tuple[float, float] | None = None
        self._at = 0  # the grid point of the observer the ECU runs
        self._pool: list[BacklashPositionObserver] = []  # the members between windows
        self._points: list[int] = []  # in a window: each member's grid point
        self._members: list[BacklashPositionObserver] = []  # in a window: the original first
        self._inertias: list[float] = []  # each member's engine inertia scale
        self._scores: list[float] = []
        self._locked_run = 0  # cycles running in locked contact (every member in a window)
        self._calm = 0  # window: cycles running the selected member has been settled
        self._cycles = 0  # window: cycles since it opened
        self._armed = False  # settled in locked contact since the last window
        #: the engine inertia scale (× nominal) of the member last selected
        self.selected_inertia_scale = math.nan
        #: windows opened, and selection changes inside them, since the ECU started
        self.windows = 0
        self.switches = 0

    @property
    def open(self) -> bool:
        """A window is open: several members run."""
        return bool(self._members)

    @property
    def members(self) -> tuple[BacklashPositionObserver, ...]:
        """The members of the open window (the original first), else ()."""
        return tuple(self._members)

    def close(self, running: BacklashPositionObserver) -> None:
        """End a window where it stands (an observer restart): ``running``, the observer
        the ECU runs (the original or a member selected since), stays; the others go back
        to the pool. The next window needs settling first."""
        if self._members:
            self._pool = [m for m in self._members if m is not running]
        self._members = []
        self._scores = []
        self._locked_run = 0
        self._armed = False

    def anchor_at(self, compliance_scale: float, inertia_scale: float) -> None:
        """The ECU has adopted this model (a learned λ or J_e, outside a window): the grid
        is around it from now on, and the observer the ECU runs is at its centre."""
        self._anchor = (compliance_scale, inertia_scale)
        self._at = 0

    def step_members(self, selected: BacklashPositionObserver, *args: Any) -> None:
        """Step every member but ``selected`` (the caller steps that one) on the same
        inputs, with the model uncertainty the ECU set on ``selected``. Not when
        ``selected`` has just left contact: the window closes on it this cycle, with no
        cycle scored (a cycle is scored only in locked contact in every member)."""
        if not _closed(selected):
            return
        for m in self._members:
            if m is not selected:
                m.engine_inertia_std_fraction = selected.engine_inertia_std_fraction
                m.step(*args)

    def step(
        self, selected: BacklashPositionObserver, inertia_scale: float
    ) -> BacklashPositionObserver:
        """After ``selected`` (in a window every member) has stepped this cycle: open,
        score, select or close. ``inertia_scale``: the engine inertia (× nominal) the ECU
        has adopted, which ``selected`` runs on. Returns the observer to run from now on
        (when it is another, :attr:`selected_inertia_scale` is its engine inertia)."""
        if not self._members:
            if self._factors:
                self._outside(selected, inertia_scale)
            return selected
        members = self._members
        if all(m.locked and _closed(m) for m in members):
            self._locked_run += 1
        else:
            self._locked_run = 0
        if self._locked_run >= self._settled_cycles:
            best, best_score = 0, math.inf
            forget, prior, scores = self._forget, self._prior, self._scores
            for i, m in enumerate(members):
                nis = m.ekf.last_nis
                if not nis <= NIS_CLIP:  # nan too: a member without an update this cycle
                    nis = NIS_CLIP
                score = forget * scores[i] + nis
                scores[i] = score
                if i:
                    score += prior
                if score < best_score:
                    best, best_score = i, score
            if members[best] is not selected:
                selected = members[best]
                self.selected_inertia_scale = self._inertias[best]
                self._at = self._points[best]
                self.switches += 1
        closed = _closed(selected)
        self._calm = self._calm + 1 if closed and selected.settled() else 0
        self._cycles += 1
        if not closed or self._calm >= self._end_cycles or self._cycles >= self._max_cycles:
            self._pool = [m for m in members if m is not selected]
            self._members = []
            self._scores = []
            self._armed = False
        return selected

    def _outside(self, obs: BacklashPositionObserver, inertia_scale: float) -> None:
        if obs.locked and _closed(obs):
            self._locked_run += 1
        else:
            self._locked_run = 0
            return
        if obs.settled():
            self._armed = True
            if len(self._pool) < len(self._factors):
                self._pool.append(clone(obs))  # one a cycle: a clone is ~0.2 ms
        elif self._armed and self._locked_run > 1 and obs.valid and self._pool_full():
            self._open(obs, inertia_scale)

    def _pool_full(self) -> bool:
        return len(self._pool) == len(self._factors)

    def _open(self, obs: BacklashPositionObserver, inertia_scale: float) -> None:
        """Copy ``obs`` into the pool, one member on each other grid point's model; the
        twist is rescaled so that the shaft torque carries over (``adopt_model`` from
        ``obs``'s compliance). The models are the grid's: built once, then cached."""
        if self._anchor is None:
            self._anchor = (obs.compliance_scale, inertia_scale)
            self._at = 0
        lam0, j0 = self._anchor
        members, inertias, points = [obs], [inertia_scale], [self._at]
        others = [i for i in range(len(self._grid)) if i != self._at]
        for m, i in zip(self._pool, others, strict=True):
            copy_into(m, obs)  # obs's state and compliance scale; m keeps its model
            scale, inertia = lam0 * self._grid[i][0], j0 * self._grid[i][1]
            m.adopt_model(self._model_for(scale, inertia), scale)
            members.append(m)
            inertias.append(inertia)
            points.append(i)
        self._pool = []
        self._members, self._inertias, self._points = members, inertias, points
        self._scores = [0.0] * len(members)
        self._calm = self._cycles = 0
        self._armed = False
        self.windows += 1
