"""Scenarios: a TOML timeline of driver inputs and parameter events.

Schema (every key optional unless marked; see docs/scenarios.md)::

    name = "tip_in_coast"
    description = "..."
    duration_s = 5.0                 # required, MIN_DURATION_S .. MAX_DURATION_S
    truck = "default_40t"            # bundled truck name or TOML path (relative to this file)
    gear = 10                        # initial gear, 1-based index into gearbox.ratios
    initial_speed_kmh = 30.0         # 0 .. MAX_INITIAL_SPEED_KMH
    grade_percent = 0.0              # positive uphill, |grade| <= MAX_GRADE_PERCENT
    brake_nm = 0.0                   # >= 0, <= max_brake_nm(truck) (checked at build_plant)
    seed = 0                         # sensor-noise seed, >= 0 (a run may override it)
    demand_nm = [[0.0, -150.0], [1.0, -150.0], [1.0, 1500.0]]
        # required: driver demand torque at the engine, piecewise linear in
        # (t_s, Nm) points; a repeated time is a step; held after the last point
    clutch_request_nm = [[0.0, 3600.0]]
        # open-loop clutch capacity request profile, same form, Nm >= 0; absent = fully closed
    [[events]]                       # applied once when t >= t_s, in file order, t_s < duration_s
    t_s = 3.0
    grade_percent = 2.0              # any of: gear, grade_percent, brake_nm,
    fd_half_gap_rad = 0.026          #   gb_half_gap_rad, fd_half_gap_rad, demand is not here

Errors name the file and the key in one line.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from plant_sim.durations import (
    MAX_DURATION_S,
    MAX_DURATION_WHY,
    MIN_DURATION_S,
    MIN_DURATION_WHY,
)
from plant_sim.errors import ConfigError, InitialSlipError
from plant_sim.params import (
    HALF_GAP_WHY,
    MAX_HALF_GAP_RAD,
    TruckParams,
    load_truck,
    read_named,
    toml_float,
)
from plant_sim.plant import Plant

#: The same bound in plant steps (one hour at the default 1 ms), for trucks with a
#: finer dt_s.
MAX_TRACE_STEPS = 3_600_000
#: Steepest grade a scenario may set, percent (26.6 degrees). Steeper than any road a
#: loaded truck climbs (public roads top out near 35 %), and the plant has no tyre
#: grip limit that would stop it; 500 % is a slip for degrees or a ratio.
MAX_GRADE_PERCENT = 50.0
#: Fastest start a scenario may set, km/h. Heavy trucks are governed to 90 km/h (EU
#: speed limiters, Directive 92/6/EEC) and no truck gearbox reaches much past 130;
#: 1e6 is a slip (rpm, m/h), and the plant would answer it with an absurd torque.
MAX_INITIAL_SPEED_KMH = 200.0
#: Tyre-road friction for the brake bound: dry asphalt's peak. The plant has no tyre
#: slip, so a brake beyond what the tyres pass to the road would stop the truck faster
#: than any road lets it.
TYRE_FRICTION = 1.0
#: Standard gravity for the brake bound (a truck file's gravity_m_per_s2 may be 0).
STANDARD_GRAVITY_M_PER_S2 = 9.81


def max_brake_nm(truck: TruckParams) -> float:
    """The most service-brake torque the tyres can pass to the road, Nm at the wheels.

    The whole weight on braked wheels at friction ``TYRE_FRICTION``: mass_kg x g x
    wheel_radius_m (192 kNm for the 40 t truck). An upper bound: real axles share it.
    """
    veh = truck.vehicle
    return veh.mass_kg * STANDARD_GRAVITY_M_PER_S2 * veh.wheel_radius_m * TYRE_FRICTION


_EVENT_KEYS = ("gear", "grade_percent", "brake_nm", "gb_half_gap_rad", "fd_half_gap_rad")
_TOP_KEYS = (
    "name", "description", "duration_s", "truck", "gear", "initial_speed_kmh", "grade_percent",
    "brake_nm", "seed", "demand_nm", "clutch_request_nm", "events",
)  # fmt: skip


@dataclass(frozen=True)
class Timeline:
    """Piecewise-linear signal through (t_s, value) points, held outside them.

    A repeated time makes a step: just before it the earlier value holds, from
    it on the later one.
    """

    times_s: tuple[float, ...]
    values: tuple[float, ...]

    def at(self, t_s: float) -> float:
        ts, vs = self.times_s, self.values
        if t_s < ts[0]:
            return vs[0]
        # last index with ts[i] <= t
        lo, hi = 0, len(ts) - 1
        if t_s >= ts[hi]:
            return vs[hi]
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if ts[mid] <= t_s:
                lo = mid
            else:
                hi = mid
        t0, t1 = ts[lo], ts[hi]
        if t1 == t0:
            return vs[hi]
        return vs[lo] + (vs[hi] - vs[lo]) * (t_s - t0) / (t1 - t0)


@dataclass(frozen=True)
class ScenarioEvent:
    """A one-shot change at ``t_s``: only the fields that are not None apply."""

    t_s: float
    gear: int | None = None
    grade_percent: float | None = None
    brake_nm: float | None = None
    gb_half_gap_rad: float | None = None
    fd_half_gap_rad: float | None = None


@dataclass(frozen=True)
class Scenario:
    """A driving manoeuvre. Time 0 is the start; the plant starts in steady motion."""

    name: str
    duration_s: float
    demand: Timeline
    description: str = ""
    truck: str | None = None
    gear: int = 10
    initial_speed_kmh: float = 30.0
    grade_percent: float = 0.0
    brake_nm: float = 0.0
    seed: int = 0
    clutch_request: Timeline | None = None
    events: tuple[ScenarioEvent, ...] = field(default_factory=tuple)
    source: str = "<scenario>"

    def load_truck(self) -> TruckParams:
        """The scenario's truck: its ``truck`` key, else the default 40 t truck."""
        if not self.truck:
            return TruckParams()
        try:
            return load_truck(self.truck)
        except ConfigError as err:
            raise ConfigError(f"{self.source}: truck = {self.truck!r}: {err}") from None

    def build_plant(self, truck: TruckParams | None = None, seed: int | None = None) -> Plant:
        """A plant in the scenario's initial state (``truck`` overrides the scenario's)."""
        truck = truck if truck is not None else self.load_truck()
        clutch0 = self.clutch_request.at(0.0) if self.clutch_request else None
        self._check_against(truck)
        steps = round(self.duration_s / truck.simulation.dt_s)
        if steps < 1:  # a coarse truck dt_s can still round a valid duration to nothing
            raise ConfigError(
                f"{self.source}: duration_s = {self.duration_s:g} s at dt_s = "
                f"{truck.simulation.dt_s:g} s is no plant step: a run needs at least one"
            )
        if steps > MAX_TRACE_STEPS:
            raise ConfigError(
                f"{self.source}: duration_s = {self.duration_s:g} s at dt_s = "
                f"{truck.simulation.dt_s:g} s is {steps} plant steps; the trace holds at most "
                f"{MAX_TRACE_STEPS} (one hour at 1 ms, about 0.9 GB)"
            )
        try:
            return Plant(
                truck,
                gear=self.gear,
                speed_m_s=self.initial_speed_kmh / 3.6,
                demand_nm=self.demand.at(0.0),
                grade_percent=self.grade_percent,
                brake_nm=self.brake_nm,
                clutch_request_nm=clutch0,
                seed=self.seed if seed is None else seed,
            )
        except InitialSlipError as err:
            closed = f"{truck.name}'s clutch.max_torque_nm (no clutch_request_nm: closed)"
            request = "clutch_request_nm at 0 s" if self.clutch_request else closed
            raise ConfigError(
                f"{self.source}: the clutch cannot hold the start: initial_speed_kmh = "
                f"{self.initial_speed_kmh:g}, grade_percent = {self.grade_percent:g}, "
                f"brake_nm = {self.brake_nm:g} and demand_nm = {self.demand.at(0.0):g} at "
                f"0 s need {err.torque_nm:.0f} Nm through it in steady motion, more than "
                f"the {err.capacity_nm:.0f} Nm of {request}"
            ) from None

    def _check_against(self, truck: TruckParams) -> None:
        """The keys only the truck can judge: gears that exist, a brake the tyres hold."""
        top = len(truck.gearbox.ratios)
        brake_max = max_brake_nm(truck)
        gears = [("gear", self.gear)]
        brakes = [("brake_nm", self.brake_nm)]
        for i, ev in enumerate(self.events):
            if ev.gear is not None:
                gears.append((f"events[{i}].gear", ev.gear))
            if ev.brake_nm is not None:
                brakes.append((f"events[{i}].brake_nm", ev.brake_nm))
        for key, gear in gears:
            if not 1 <= gear <= top:
                raise ConfigError(
                    f"{self.source}: {key} = {gear}: gear {gear} does not exist: "
                    f"{truck.name}'s gearbox has 1..{top}"
                )
        for key, brake in brakes:
            if brake > brake_max:
                raise ConfigError(
                    f"{self.source}: {key} = {brake:g} must be <= {brake_max:.0f} Nm, what "
                    f"{truck.name}'s tyres pass to the road (vehicle.mass_kg x "
                    f"{STANDARD_GRAVITY_M_PER_S2:g} m/s2 x vehicle.wheel_radius_m x friction "
                    f"{TYRE_FRICTION:g}); the plant has no tyre slip to stop a larger one"
                )

    def apply(self, plant: Plant) -> None:
        """Set the driver inputs and due events for the plant's current time.

        Call before every ``plant.step``. Events fire once, the first time the
        plant's time reaches them (tracked on the plant, so a scenario object
        can drive many plants).
        """
        t = plant.cycle * plant.dt_s
        plant.set_demand(self.demand.at(t))
        fired = plant.scenario_events_fired
        while fired < len(self.events) and self.events[fired].t_s <= t + 1e-12:
            ev = self.events[fired]
            if ev.gear is not None:
                plant.set_gear(ev.gear)
            if ev.grade_percent is not None:
                plant.set_grade(ev.grade_percent)
            if ev.brake_nm is not None:
                plant.set_brake(ev.brake_nm)
            if ev.gb_half_gap_rad is not None or ev.fd_half_gap_rad is not None:
                plant.set_backlash(
                    gb_half_gap_rad=ev.gb_half_gap_rad, fd_half_gap_rad=ev.fd_half_gap_rad
                )
            fired += 1
        plant.scenario_events_fired = fired

    def clutch_request_at(self, t_s: float, fully_closed_nm: float) -> float:
        """Open-loop clutch request at ``t_s``: the profile, else fully closed."""
        return self.clutch_request.at(t_s) if self.clutch_request else fully_closed_nm


def _number(src: str, key: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{src}: {key} must be a number, got {value!r}")
    v = toml_float(f"{src}: {key}", value)
    if v != v or v in (float("inf"), float("-inf")):
        raise ConfigError(f"{src}: {key} must be finite, got {value!r}")
    if positive and v <= 0.0:
        raise ConfigError(f"{src}: {key} must be > 0, got {value!r}")
    return v


def _integer(src: str, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{src}: {key} must be an integer, got {value!r}")
    return value


def _grade(src: str, key: str, value: float) -> float:
    if abs(value) > MAX_GRADE_PERCENT:
        raise ConfigError(
            f"{src}: {key} must be within +-{MAX_GRADE_PERCENT:g} % (26.6 degrees, steeper "
            f"than any truck road), got {value:g}"
        )
    return value


def _timeline(src: str, key: str, value: Any, *, minimum: float | None = None) -> Timeline:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{src}: {key} must be a non-empty list of [t_s, value] pairs")
    times: list[float] = []
    vals: list[float] = []
    for i, point in enumerate(value):
        if not isinstance(point, list) or len(point) != 2:
            raise ConfigError(f"{src}: {key}[{i}] must be a [t_s, value] pair, got {point!r}")
        t = _number(src, f"{key}[{i}] time", point[0])
        if times and t < times[-1]:
            raise ConfigError(f"{src}: {key}[{i}] time {t} goes back before {times[-1]}")
        if t < 0.0:
            raise ConfigError(f"{src}: {key}[{i}] time must be >= 0, got {t}")
        times.append(t)
        v = _number(src, f"{key}[{i}] value", point[1])
        if minimum is not None and v < minimum:
            raise ConfigError(f"{src}: {key}[{i}] value must be >= {minimum:g}, got {v:g}")
        vals.append(v)
    return Timeline(tuple(times), tuple(vals))


def scenario_from_dict(data: dict[str, Any], source: str, base_dir: Path | None) -> Scenario:
    """Validate a parsed scenario document (see the module docstring for the schema)."""
    src = source
    for key in data:
        if key not in _TOP_KEYS:
            raise ConfigError(f"{src}: unknown key {key!r} (known: {', '.join(_TOP_KEYS)})")
    if "duration_s" not in data:
        raise ConfigError(f"{src}: missing required key 'duration_s'")
    if "demand_nm" not in data:
        raise ConfigError(f"{src}: missing required key 'demand_nm'")
    duration = _number(src, "duration_s", data["duration_s"], positive=True)
    if duration < MIN_DURATION_S:
        raise ConfigError(
            f"{src}: duration_s must be >= {MIN_DURATION_S:g} s ({MIN_DURATION_WHY}), "
            f"got {duration:g}"
        )
    if duration > MAX_DURATION_S:
        raise ConfigError(
            f"{src}: duration_s must be <= {MAX_DURATION_S:g} s ({MAX_DURATION_WHY}), "
            f"got {duration:g}"
        )
    truck = data.get("truck")
    if truck is not None:
        if not isinstance(truck, str):
            raise ConfigError(f"{src}: truck must be a bundled name or a file path")
        if truck.endswith(".toml") and base_dir is not None and not Path(truck).is_absolute():
            truck = str(base_dir / truck)
    events: list[ScenarioEvent] = []
    raw_events = data.get("events", [])
    if not isinstance(raw_events, list):
        raise ConfigError(f"{src}: events must be an array of tables ([[events]])")
    last_t = 0.0
    for i, ev in enumerate(raw_events):
        where = f"events[{i}]"
        if not isinstance(ev, dict):
            raise ConfigError(f"{src}: {where} must be a table")
        if "t_s" not in ev:
            raise ConfigError(f"{src}: {where} needs t_s")
        for key in ev:
            if key != "t_s" and key not in _EVENT_KEYS:
                raise ConfigError(
                    f"{src}: {where}: unknown key {key!r} (known: t_s, {', '.join(_EVENT_KEYS)})"
                )
        t = _number(src, f"{where}.t_s", ev["t_s"])
        if t < 0.0:  # not "before the previous event (0.0)": the first has none
            raise ConfigError(f"{src}: {where}.t_s must be >= 0, got {t:g}")
        if t < last_t:
            raise ConfigError(f"{src}: {where}.t_s {t} is before the previous event ({last_t})")
        if t >= duration:
            raise ConfigError(
                f"{src}: {where}.t_s = {t:g} is not before duration_s = {duration:g}: "
                "it would never fire"
            )
        last_t = t
        kw: dict[str, Any] = {}
        for key in _EVENT_KEYS:
            if key in ev:
                if key == "gear":
                    kw[key] = _integer(src, f"{where}.gear", ev[key])
                else:
                    v = _number(src, f"{where}.{key}", ev[key])
                    if key == "grade_percent":
                        _grade(src, f"{where}.{key}", v)
                    elif v < 0.0:
                        raise ConfigError(f"{src}: {where}.{key} must be >= 0, got {v}")
                    elif key.endswith("_half_gap_rad") and v > MAX_HALF_GAP_RAD:
                        raise ConfigError(
                            f"{src}: {where}.{key} must be <= {MAX_HALF_GAP_RAD:g} rad "
                            f"({HALF_GAP_WHY}), got {v:g}"
                        )
                    kw[key] = v
        events.append(ScenarioEvent(t_s=t, **kw))
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ConfigError(f"{src}: name must be a string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{src}: description must be a string")
    speed = _number(src, "initial_speed_kmh", data.get("initial_speed_kmh", 30.0))
    if speed < 0.0:
        raise ConfigError(f"{src}: initial_speed_kmh must be >= 0, got {speed}")
    if speed > MAX_INITIAL_SPEED_KMH:
        raise ConfigError(
            f"{src}: initial_speed_kmh must be <= {MAX_INITIAL_SPEED_KMH:g} (heavy trucks are "
            f"governed to 90 km/h), got {speed:g}"
        )
    brake = _number(src, "brake_nm", data.get("brake_nm", 0.0))
    if brake < 0.0:
        raise ConfigError(f"{src}: brake_nm must be >= 0, got {brake}")
    gear = _integer(src, "gear", data.get("gear", 10))
    if gear < 1:
        raise ConfigError(f"{src}: gear must be >= 1, got {gear}")
    seed = _integer(src, "seed", data.get("seed", 0))
    if seed < 0:
        raise ConfigError(f"{src}: seed must be >= 0 (numpy seeds are non-negative), got {seed}")
    grade = _grade(
        src, "grade_percent", _number(src, "grade_percent", data.get("grade_percent", 0.0))
    )
    clutch = data.get("clutch_request_nm")
    return Scenario(
        name=name,
        description=description,
        duration_s=duration,
        demand=_timeline(src, "demand_nm", data["demand_nm"]),
        truck=truck,
        gear=gear,
        initial_speed_kmh=speed,
        grade_percent=grade,
        brake_nm=brake,
        seed=seed,
        clutch_request=(
            _timeline(src, "clutch_request_nm", clutch, minimum=0.0) if clutch is not None else None
        ),
        events=tuple(events),
        source=source,
    )


def bundled_scenarios() -> list[str]:
    """Names of the scenario files shipped with the package."""
    root = resources.files("plant_sim") / "data" / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by bundled name (e.g. ``tip_in_coast``) or by TOML file path."""
    text, source = read_named("scenarios", name_or_path, bundled_scenarios)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None
    path = Path(name_or_path)
    base_dir = path.parent if (path.suffix == ".toml" or path.exists()) else None
    return scenario_from_dict(data, source, base_dir)
