"""`hil rerun LOG --out DIR`: the ECU run again offline on any recorded bus log.

``hil replay`` checks a lockstep rehearsal byte for byte: every ECU frame there answers a
SimTick. A truck's recording (``candump -L can0``, with the ECU on the bus or not) or a
rehearsal in real-time timing has no tick to say which frames each ECU cycle saw, so this
command rebuilds the cycles from the log's time stamps and runs a fresh ECU (its shell
and core, as ``ecu run`` builds them, any ``--ecu-config`` and ``--controller``) on them:

- where the log holds the recorded ECU's ClutchTorqueRequest frames, the re-run steps at
  each of them, on the input frames logged before it: the frames the recorded ECU had
  when it sent that request. The cycle number goes up by one a request, and by the
  deadlines skipped where the status's OverrunCount says the recorded ECU overran. Frames
  logged between the recorded ECU's deadline and its request (its step's fraction of a
  millisecond) count in that cycle, one cycle early;
- without them, every period on the log's clock, half a period after the log's first
  input frame and every period from there (halfway between the arrivals of a frame sent
  every period, so a little jitter in the stamps moves no frame across a cycle), as a
  freshly started ``ecu run --timing realtime`` would have stepped;
- a lockstep log's SimTicks give the cycles exactly, as ``ecu run --timing lockstep``
  takes them (``hil replay`` is the byte-for-byte check of such a log).

Each cycle's frames are stamped with the cycle's time (cycle x period), as the real-time
loop stamps them, so staleness reads as it did on the bus. The ECU's own frames and the
J1939 network-management frames are not inputs. The re-run starts cold: a recorded ECU
that had been running (its learned shafts, its observers settled) differs at first.

Written to ``DIR``: ``ecu_outputs.csv`` (one row per cycle, the columns of a rehearsal's
file: the re-run ECU's request and status, wheel-side angles in rad, the truth from
SimTruthBacklash frames where the log has them; then :data:`INPUT_COLUMNS`, what it
stepped on, and :data:`RECORDED_COLUMNS`, the recorded ECU's), ``summary.json`` (keys:
:data:`SUMMARY_KEYS`) and ``plots.png`` (the speeds it saw, then the re-run against the
recorded ECU: position, request, mode; ``--no-plot`` skips it). It
prints where the re-run ECU and the recorded one differ: the cycles whose controller or
request mode differs, the request's and the position estimate's largest differences and
the first cycle that differs.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import can
import numpy as np

from dbc.candump import read_log
from dbc.codec import J1939_ID_MASK, load_database
from dbc.j1939 import is_network_management
from ecu.shell import is_sim_tick, parse_sim_tick
from ecu.signals import EcuInputs
from hil.rehearse import decode_payload, ecu_columns, ecu_row, write_csv

_DB = load_database()
_REQUEST_KEY: Final = _DB.message("ClutchTorqueRequest").frame_id & J1939_ID_MASK
_STATUS_KEY: Final = _DB.message("BacklashEcuStatus").frame_id & J1939_ID_MASK
_TRUTH_KEY: Final = _DB.message("SimTruthBacklash").frame_id & J1939_ID_MASK

#: how the cycles were rebuilt (``summary.json``'s ``steps``)
STEPS_RECORDED_ECU: Final = "recorded ECU"
STEPS_LOG_CLOCK: Final = "log clock"
STEPS_SIM_TICKS: Final = "SimTicks"

#: ``summary.json``: the log, how its cycles were rebuilt, the cycles run, the input
#: frames fed, the calibration and controller, and the comparison with the recorded ECU
#: (None where the log holds none): cycles compared, cycles whose controller mode or
#: request mode differs, the request's largest |difference| (Nm, cycles where both ask
#: for one), the position estimate's (mrad at the wheel, cycles where both call it valid),
#: the first cycle that differs in any of them
SUMMARY_KEYS: Final = (
    "log",
    "steps",
    "cycles",
    "input_frames",
    "ecu_config",
    "controller",
    "compared_cycles",
    "mode_differs_cycles",
    "request_max_diff_nm",
    "position_max_diff_mrad",
    "first_differing_cycle",
)


#: the recorded ECU's columns after the rehearsal's in ``ecu_outputs.csv`` (NaN where the
#: log holds no recorded ECU frames for that cycle)
RECORDED_COLUMNS: Final = (
    "recorded_request_nm",
    "recorded_request_mode",
    "recorded_controller_mode",
    "recorded_position_rad",
)


#: the inputs the re-run ECU stepped on, in ``ecu_outputs.csv`` after the rehearsal's
#: columns (SI, as the ECU decoded them: engine and gearbox output-shaft speed, the mean of
#: the two wheel speeds, the engine's actual torque, the gear; NaN: missing or stale)
INPUT_COLUMNS: Final = (
    "input_engine_speed_rad_s",
    "input_output_shaft_speed_rad_s",
    "input_wheel_speed_rad_s",
    "input_engine_torque_nm",
    "input_gear",
)


def _input_row(inputs: EcuInputs | None) -> tuple[float, ...]:
    if inputs is None:
        return (math.nan,) * len(INPUT_COLUMNS)
    left, right = inputs.wheel_speed_left_rad_s, inputs.wheel_speed_right_rad_s
    values = (
        inputs.engine_speed_rad_s,
        inputs.output_shaft_speed_rad_s,
        None if left is None or right is None else 0.5 * (left + right),
        inputs.engine_torque_nm,
        inputs.gear,
    )
    return tuple(math.nan if v is None else v for v in values)


#: the longest stretch re-run on a log's own clock (no recorded ECU): a day of cycles
#: (8.6 million, ~10 GB), and a log whose stamps jump (two clocks) is no drive
MAX_CLOCK_SPAN_S: Final = 24 * 3600.0


def _key(msg: can.Message) -> int:
    return msg.arbitration_id & J1939_ID_MASK if msg.is_extended_id else -1


#: a recorded ECU cycle, as :func:`_recorded` packs it: the request (Nm) and request mode,
#: the controller mode, the position estimate (rad at the wheel), whether it was valid and
#: the overrun count (NaN everywhere: no recorded frames for that cycle)
_REQ, _REQ_MODE, _MODE, _POS, _POS_VALID, _OVERRUNS = range(6)
_NOT_RECORDED: Final = (math.nan,) * 6


def _recorded(request: bytes | bytearray, status: bytes | bytearray) -> tuple[float, ...]:
    """One recorded cycle from its request and status payloads (six floats, not the decoded
    dicts: a truck's hour of log is 360 000 cycles)."""
    req = decode_payload("ClutchTorqueRequest", request)
    st = decode_payload("BacklashEcuStatus", status)
    return (
        req["ClutchTorqueReq_Nm"],
        req["ClutchTorqueReqMode"],
        st["ControllerMode"],
        st["BacklashPosition_rad"],
        st["PositionEstimateValid"],
        st["OverrunCount"],
    )


@dataclass
class RerunResult:
    """The re-run's outputs, one row per cycle, and how they compare with the recorded ECU."""

    steps: str
    table: dict[str, np.ndarray]
    input_frames: int
    #: one row per re-run cycle (:func:`_recorded`'s columns; NaN: nothing recorded)
    recorded: np.ndarray = field(default_factory=lambda: np.empty((0, 6)))
    #: one row per re-run cycle (:data:`INPUT_COLUMNS`)
    inputs: np.ndarray = field(default_factory=lambda: np.empty((0, len(INPUT_COLUMNS))))
    #: the ECU's final-drive ratio (the plot's output-shaft speed at the wheel)
    final_drive_ratio: float = 1.0

    def input_columns(self) -> dict[str, np.ndarray]:
        """The inputs each re-run cycle stepped on, by :data:`INPUT_COLUMNS` name."""
        return {name: self.inputs[:, i] for i, name in enumerate(INPUT_COLUMNS)}

    def recorded_columns(self) -> dict[str, np.ndarray]:
        """The recorded ECU's request (Nm), request mode, controller mode and position
        estimate (rad at the wheel) of each re-run cycle, NaN where the log holds none
        (or the recorded position was not valid)."""
        r = self.recorded
        position = np.where(r[:, _POS_VALID] == 1, r[:, _POS], np.nan)
        columns = (r[:, _REQ], r[:, _REQ_MODE], r[:, _MODE], position)
        return dict(zip(RECORDED_COLUMNS, columns, strict=True))

    def comparison(self) -> dict[str, Any]:
        """The comparison keys of :data:`SUMMARY_KEYS` (None where nothing was recorded)."""
        t, r = self.table, self.recorded
        seen = np.isfinite(r[:, _MODE])
        if not seen.any():
            return {k: None for k in SUMMARY_KEYS[6:]}
        mode = seen & (
            (r[:, _MODE] != t["controller_mode"]) | (r[:, _REQ_MODE] != t["request_mode"])
        )
        # the request where both asked for one, the position where both called it valid
        both_req = seen & (r[:, _REQ_MODE] == 1) & (t["request_mode"] == 1)
        dreq = np.where(both_req, np.abs(r[:, _REQ] - t["request_nm"]), 0.0)
        both = seen & (r[:, _POS_VALID] == 1) & (t["position_valid"] == 1)
        dpos = np.where(both, np.abs(r[:, _POS] - t["position_rad"]), 0.0)
        differs = np.flatnonzero(mode | (dreq != 0.0) | (dpos != 0.0))
        return {
            "compared_cycles": int(seen.sum()),
            "mode_differs_cycles": int(mode.sum()),
            "request_max_diff_nm": round(float(np.nanmax(dreq)), 3),
            "position_max_diff_mrad": round(float(np.nanmax(dpos)) * 1e3, 4),
            "first_differing_cycle": int(t["cycle"][differs[0]]) if differs.size else None,
        }


def _split(
    messages: Sequence[can.Message],
) -> tuple[list[can.Message], list[can.Message], list[can.Message], bool]:
    """(the input frames with the SimTicks among them, the input frames alone, the recorded
    ECU's request and status frames, whether a SimTick says lockstep)."""
    stream: list[can.Message] = []
    feed: list[can.Message] = []
    ecu: list[can.Message] = []
    lockstep = False
    for msg in messages:
        if is_network_management(msg):
            continue
        if _key(msg) in (_REQUEST_KEY, _STATUS_KEY):
            ecu.append(msg)
            continue
        stream.append(msg)  # a lockstep log's SimTicks are its cycle boundaries
        if is_sim_tick(msg):
            tick = parse_sim_tick(msg)
            lockstep = lockstep or (tick is not None and tick.lockstep)
        else:
            feed.append(msg)
    return stream, feed, ecu, lockstep


def rerun_messages(
    messages: Sequence[can.Message],
    *,
    ecu_config: Path | None = None,
    controller: str | None = None,
    source: str = "the log",
) -> RerunResult:
    """Run a fresh ECU on a log's input frames (module docstring); a RuntimeError naming
    ``source`` when it holds no input frame."""
    from ecu.run_command import build_shell

    stream, feed, ecu_frames, lockstep = _split(messages)
    if not feed:
        raise RuntimeError(
            f"{source}: no input frames (EEC1, ETC1, ETC2, CVW, WheelSpeedHiRes): nothing "
            "for the ECU to run on"
        )
    if controller == "oracle" and not any(_key(m) == _TRUTH_KEY for m in feed):
        raise RuntimeError(
            f"{source}: no SimTruthBacklash frames, which the oracle controller reads (a "
            "bench log's plant sends them; on a truck's log use observer or baseline)"
        )
    shell = build_shell(ecu_config, controller, bench=controller == "oracle")
    period = shell.period_s
    rows: list[tuple[float, ...]] = []
    recorded: list[tuple[float, ...]] = []
    seen: list[tuple[float, ...]] = []
    truth: dict[str, float] = {}

    def note_truth(msg: can.Message) -> None:
        nonlocal truth
        if _key(msg) == _TRUTH_KEY and len(msg.data) == 8:
            truth = decode_payload("SimTruthBacklash", msg.data)

    def row(cycle: int, frames: list[can.Message]) -> tuple[float, ...]:
        seen.append(_input_row(shell.last_inputs))
        request = decode_payload("ClutchTorqueRequest", frames[0].data)
        return ecu_row(
            cycle, period, request, decode_payload("BacklashEcuStatus", frames[1].data), truth
        )

    if lockstep:
        steps = STEPS_SIM_TICKS
        answers = _lockstep_answers(messages)
        for msg in stream:
            if not is_sim_tick(msg):
                note_truth(msg)
                shell.buffer(msg)
                continue
            frames, _end = shell.on_tick(msg)
            if frames and shell.last_cycle is not None:
                rows.append(row(shell.last_cycle, frames))
                recorded.append(answers.get(shell.last_cycle, _NOT_RECORDED))
    else:
        # in time order (a log merged from several receivers may not be; ties keep theirs)
        feed = sorted(feed, key=lambda m: m.timestamp)
        ecu_frames = sorted(ecu_frames, key=lambda m: m.timestamp)
        # each ECU step sends a request and its status; a request alone is the final "no
        # request" frame of a stop (or a log cut between the two), not a step
        statuses = _status_after(ecu_frames)
        requests = [m for m in ecu_frames if id(m) in statuses]
        if requests:
            steps = STEPS_RECORDED_ECU
            instants = [m.timestamp for m in requests]
            pairs = [_recorded(m.data, statuses[id(m)].data) for m in requests]
            cycles = _recorded_cycles(instants, [p[_OVERRUNS] for p in pairs], period)
        else:
            steps = STEPS_LOG_CLOCK
            t0, t_end = feed[0].timestamp, feed[-1].timestamp
            if t_end - t0 > MAX_CLOCK_SPAN_S:
                raise RuntimeError(
                    f"{source}: its frames span {t_end - t0:.0f} s, more than "
                    f"{MAX_CLOCK_SPAN_S / 3600:g} h of ECU cycles on the log's clock (time "
                    "stamps from two clocks? several drives?): cut it into drives"
                )
            # halfway between the arrivals of a frame sent every period: a little jitter in
            # the log's stamps does not move a frame across a cycle
            instants = [t0 + (k + 0.5) * period for k in range(int((t_end - t0) / period) + 1)]
            cycles = list(range(len(instants)))
            pairs = [_NOT_RECORDED] * len(instants)
        j = 0
        for instant, cycle, pair in zip(instants, cycles, pairs, strict=True):
            while j < len(feed) and feed[j].timestamp < instant:
                note_truth(feed[j])
                shell.ingest(feed[j], cycle * period)
                j += 1
            frames = shell.step(cycle, lag_s=0.0, overruns=0)
            rows.append(row(cycle, frames))
            recorded.append(pair)
    return RerunResult(
        steps,
        ecu_columns(rows),
        len(feed),
        np.array(recorded).reshape(-1, 6),
        np.array(seen, dtype=float).reshape(-1, len(INPUT_COLUMNS)),
        shell.final_drive_ratio,
    )


def _recorded_cycles(
    instants: Sequence[float], overruns: Sequence[float], period: float
) -> list[int]:
    """The recorded ECU's cycle numbers, from 0: one more per request, and where its
    status says it overran (OverrunCount went up) the deadlines it skipped, from the gap
    to the request before. A late stamp alone (the recorder's, the bus's jitter) is no
    skipped cycle: the real-time loop skips deadlines only when a step overruns. (The count
    saturates at 250: skips after the 250th overrun read as one cycle each.)"""
    cycles = [0]
    for n in range(1, len(instants)):
        skipped = 0
        if overruns[n] > overruns[n - 1]:
            skipped = max(0, round((instants[n] - instants[n - 1]) / period) - 1)
        cycles.append(cycles[-1] + 1 + skipped)
    return cycles


def _status_after(ecu_frames: Sequence[can.Message]) -> dict[int, can.Message]:
    """Each recorded request's status frame (the status the ECU sent right after it, before
    its next request), by the request's ``id``."""
    out: dict[int, can.Message] = {}
    last: can.Message | None = None
    for msg in ecu_frames:
        if _key(msg) == _REQUEST_KEY:
            last = msg if len(msg.data) == 4 else None
        elif last is not None and len(msg.data) == 7:
            out[id(last)] = msg
            last = None
    return out


def _lockstep_answers(messages: Sequence[can.Message]) -> dict[int, tuple[float, ...]]:
    """A lockstep log's recorded ECU cycles (:func:`_recorded`) by the cycle of the SimTick
    they answer: the first request and the first status after that tick."""
    requests: dict[int, bytes | bytearray] = {}
    out: dict[int, tuple[float, ...]] = {}
    cycle: int | None = None
    for msg in messages:
        if is_sim_tick(msg):
            tick = parse_sim_tick(msg)
            cycle = tick.cycle if tick is not None else cycle
            continue
        key = _key(msg)
        if cycle is None or key not in (_REQUEST_KEY, _STATUS_KEY):
            continue
        if key == _REQUEST_KEY and len(msg.data) == 4:
            requests.setdefault(cycle, msg.data)
        elif len(msg.data) == 7 and cycle in requests and cycle not in out:
            out[cycle] = _recorded(requests[cycle], msg.data)
    return out


def rerun_log(
    path: Path,
    out: Path,
    *,
    ecu_config: Path | None = None,
    controller: str | None = None,
    plots: bool = True,
) -> tuple[RerunResult, dict[str, Any]]:
    """Re-run the ECU on the log at ``path``; write ``out``/ecu_outputs.csv,
    ``out``/summary.json and (``plots``) ``out``/plots.png. Returns (the result, the
    summary)."""
    if out.exists() and not out.is_dir():
        raise RuntimeError(f"--out {out}: not a directory")
    result = rerun_messages(
        read_log(path), ecu_config=ecu_config, controller=controller, source=str(path)
    )
    out.mkdir(parents=True, exist_ok=True)
    columns = {**result.table, **result.input_columns(), **result.recorded_columns()}
    write_csv(columns, out / "ecu_outputs.csv")
    if plots:
        plot_rerun(result, out / "plots.png", title=f"hil rerun {path.name}")
    summary: dict[str, Any] = {
        "log": str(path),
        "steps": result.steps,
        "cycles": len(result.table["cycle"]),
        "input_frames": result.input_frames,
        "ecu_config": str(ecu_config) if ecu_config else None,
        "controller": controller,
        **result.comparison(),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return result, summary


def plot_rerun(result: RerunResult, path: Path, title: str = "") -> Path:
    """Four panels per cycle: the speeds the re-run ECU stepped on (output shaft at the
    wheel, wheels); then the re-run ECU against the recorded one (and the truth where the
    log has SimTruthBacklash): the position estimate and half gap at the wheel, the clutch
    request with the engine torque it saw, the controller mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, rec, seen = result.table, result.recorded_columns(), result.input_columns()
    ts = t["t_s"]
    fig, all_ax = plt.subplots(4, 1, figsize=(10, 12), sharex=True)
    speeds, ax = all_ax[0], all_ax[1:]
    speeds.step(
        ts,
        seen["input_output_shaft_speed_rad_s"] / result.final_drive_ratio,
        where="post",
        label="output shaft / n_fd",
    )
    speeds.step(ts, seen["input_wheel_speed_rad_s"], where="post", label="wheels (mean)")
    speeds.set_ylabel("speed the ECU saw\nat wheel [rad/s]")
    if np.isfinite(t["true_position_rad"]).any():
        ax[0].plot(ts, t["true_position_rad"] * 1e3, "k", lw=1, label="true position")
    ax[0].step(
        ts,
        np.where(t["position_valid"] == 1, t["position_rad"], np.nan) * 1e3,
        where="post",
        label="re-run: position",
    )
    ax[0].step(ts, t["half_gap_rad"] * 1e3, where="post", label="re-run: half gap")
    ax[0].step(
        ts, rec["recorded_position_rad"] * 1e3, ":", where="post", label="recorded ECU: position"
    )
    ax[0].set_ylabel("final-drive backlash\nat wheel [mrad]")
    ax[1].step(
        ts,
        np.where(t["request_mode"] == 1, t["request_nm"], np.nan),
        where="post",
        label="re-run: clutch request (controlled)",
    )
    recorded_request = np.where(
        rec["recorded_request_mode"] == 1, rec["recorded_request_nm"], np.nan
    )
    ax[1].step(ts, recorded_request, ":", where="post", label="recorded ECU: request")
    ax[1].step(ts, seen["input_engine_torque_nm"], where="post", label="engine torque (EEC1)")
    ax[1].set_ylabel("torque [Nm]")
    ax[2].step(ts, t["controller_mode"], where="post", label="re-run (0 pt,1 ct,2 cr,3 fb)")
    ax[2].step(ts, rec["recorded_controller_mode"] + 0.05, ":", where="post", label="recorded ECU")
    ax[2].set_ylabel("controller mode")
    ax[2].set_xlabel(f"time [s] ({result.steps})")
    for a in all_ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def describe(summary: dict[str, Any]) -> list[str]:
    """The lines ``hil rerun`` prints."""
    where = {
        STEPS_RECORDED_ECU: "at the recorded ECU's requests",
        STEPS_LOG_CLOCK: "every period on the log's clock (no ECU frames in it)",
        STEPS_SIM_TICKS: "on the log's SimTicks",
    }[summary["steps"]]
    lines = [f"re-ran {summary['cycles']} cycles {where}, on {summary['input_frames']} frames"]
    if summary["compared_cycles"] is None:
        lines.append("nothing to compare: the log holds no frames of a recorded ECU")
    else:
        first = summary["first_differing_cycle"]
        lines.append(
            f"against the recorded ECU over {summary['compared_cycles']} cycles: controller "
            f"mode differs in {summary['mode_differs_cycles']}, request by at most "
            f"{summary['request_max_diff_nm']:g} Nm, position estimate by at most "
            f"{summary['position_max_diff_mrad']:g} mrad; "
            + ("no cycle differs" if first is None else f"first difference at cycle {first}")
        )
    return lines


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "rerun",
        help="re-run the ECU offline on any recorded bus log (a truck's, a real-time "
        "rehearsal's) and write its outputs",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=Path, help="candump -L log")
    p.add_argument("--out", type=Path, required=True, help="folder for the outputs")
    p.add_argument("--ecu-config", type=Path, help="ECU TOML (default: the bundled one)")
    p.add_argument(
        "--controller",
        choices=("observer", "baseline", "oracle"),
        help="override the configured controller (oracle: only on a log with SimTruth)",
    )
    p.add_argument("--no-plot", action="store_true", help="skip plots.png")
    p.set_defaults(func=_rerun_cmd)


def _rerun_cmd(args: argparse.Namespace) -> int:
    _result, summary = rerun_log(
        args.log,
        args.out,
        ecu_config=args.ecu_config,
        controller=args.controller,
        plots=not args.no_plot,
    )
    for line in describe(summary):
        print(line)
    names = ["ecu_outputs.csv", "summary.json", *([] if args.no_plot else ["plots.png"])]
    print(f"wrote {', '.join(str(args.out / n) for n in names)}")
    return 0
