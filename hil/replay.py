"""`hil replay LOG`: run a recorded lockstep log through the ECU offline and diff its outputs.

openpilot process-replay style: the log's input frames (everything the ECU did not send)
are fed to a fresh ECU shell + core exactly as ``ecu run --timing lockstep`` would see
them - buffered until each SimTick, then stepped at cycle x period - and the two frames
the ECU produces per tick are compared byte for byte with the ClutchTorqueRequest and
BacklashEcuStatus the recorded ECU sent after that tick. Any difference is reported per
cycle and signal; the exit status is 1 if there is one. A frame the replayed ECU sends
that the log does not have (a truncated or incomplete recording) is a difference too.

A golden log lives in ``tests/hil/golden/`` with a JSON sidecar (scenario, controller,
seed, duration). After an intended behaviour change, regenerate it with::

    python -m hil.cli replay tests/hil/golden/tip_in_coast_observer.log --regenerate

which re-runs the rehearsal the sidecar describes and overwrites the log.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from dbc.candump import read_log
from dbc.codec import J1939_ID_MASK, load_database
from ecu.errors import ConfigError
from ecu.shell import is_sim_tick, parse_sim_tick

_DB = load_database()
_REQUEST_KEY = _DB.message("ClutchTorqueRequest").frame_id & J1939_ID_MASK
_STATUS_KEY = _DB.message("BacklashEcuStatus").frame_id & J1939_ID_MASK
_ECU_KEYS = frozenset({_REQUEST_KEY, _STATUS_KEY})
_NAMES = {_REQUEST_KEY: "ClutchTorqueRequest", _STATUS_KEY: "BacklashEcuStatus"}


class RealTimeLogError(RuntimeError):
    """The log's SimTicks say it was recorded in real time: there is nothing to replay."""


@dataclass
class Mismatch:
    cycle: int
    message: str
    signals: dict[str, tuple[float, float]]  # name -> (logged, replayed)

    def describe(self) -> str:
        diffs = ", ".join(
            f"{k}: log {a:.6g} vs replay {b:.6g}" for k, (a, b) in self.signals.items()
        )
        return f"cycle {self.cycle} {self.message}: {diffs or 'bytes differ'}"


@dataclass
class ReplayReport:
    cycles: int = 0
    compared_frames: int = 0
    missing_in_log: int = 0
    mismatches: list[Mismatch] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No difference: every frame the replayed ECU sent is in the log, byte for byte.
        A frame missing from the log (a truncated or incomplete recording) is a
        difference too: the log cannot show the ECU behaved the same."""
        return not self.mismatches and self.missing_in_log == 0 and self.cycles > 0

    def verdict(self) -> str:
        """One line: no differences, or which kinds there are (what exit status 1 means)."""
        if self.ok:
            return "no differences: every replayed frame matches the log byte for byte"
        kinds = []
        if self.cycles == 0:
            kinds.append("no cycle replayed (no SimTick in the log)")
        if self.mismatches:
            kinds.append(f"{len(self.mismatches)} frames differ")
        if self.missing_in_log:
            kinds.append(
                f"{self.missing_in_log} frames the replayed ECU sent are missing in the log "
                "(truncated or incomplete recording?)"
            )
        return "differences: " + "; ".join(kinds)

    def summary(self, limit: int = 10) -> str:
        head = (
            f"replayed {self.cycles} cycles, compared {self.compared_frames} frames: "
            f"{len(self.mismatches)} mismatching, {self.missing_in_log} missing in the log"
        )
        lines = [head] + [m.describe() for m in self.mismatches[:limit]]
        if len(self.mismatches) > limit:
            lines.append(f"... and {len(self.mismatches) - limit} more")
        lines.append(self.verdict())
        return "\n".join(lines)


def _signals(name: str, data: bytes) -> dict[str, float]:
    layout = _DB.message(name)
    word = int.from_bytes(data, "little")
    return {s.name: ((word >> s.start) & s.mask) * s.scale + s.offset for s in layout.signals}


def _diff(cycle: int, logged: can.Message, replayed: can.Message) -> Mismatch | None:
    key = logged.arbitration_id & J1939_ID_MASK
    if (replayed.arbitration_id & J1939_ID_MASK) != key:
        return Mismatch(cycle, "frame order", {})
    if bytes(logged.data) == bytes(replayed.data):
        return None
    name = _NAMES[key]
    a, b = _signals(name, bytes(logged.data)), _signals(name, bytes(replayed.data))
    diffs = {
        k: (a[k], b[k]) for k in a if not (a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k])))
    }
    return Mismatch(cycle, name, diffs)


def replay_messages(
    messages: Sequence[can.Message],
    *,
    ecu_config: Path | None = None,
    controller: str | None = None,
) -> ReplayReport:
    """Replay a lockstep log's frames through a fresh ECU; compare with its recorded outputs."""
    from ecu.run_command import build_shell

    shell = build_shell(ecu_config, controller, bench=controller == "oracle")
    report = ReplayReport()
    expected: list[can.Message] = []  # replayed frames still waiting for their logged twin
    cycle = -1
    for msg in messages:
        key = msg.arbitration_id & J1939_ID_MASK if msg.is_extended_id else -1
        if key in _ECU_KEYS:
            if not expected:
                continue  # e.g. the final "no request" frame on shutdown
            replayed = expected.pop(0)
            report.compared_frames += 1
            mismatch = _diff(cycle, msg, replayed)
            if mismatch is not None:
                report.mismatches.append(mismatch)
            continue
        if is_sim_tick(msg):
            tick = parse_sim_tick(msg)
            if tick is not None and not tick.lockstep:
                raise RealTimeLogError(
                    "recorded in real-time timing (its SimTicks say so): only lockstep logs "
                    "tie every ECU frame to a SimTick (record with --timing lockstep; "
                    "`hil rerun` re-runs any log)"
                )
            report.missing_in_log += len(expected)
            expected = []
            frames, _end = shell.on_tick(msg)
            if frames:
                cycle = shell.last_cycle if shell.last_cycle is not None else cycle
                report.cycles += 1
                expected = list(frames)
            continue
        shell.buffer(msg)
    report.missing_in_log += len(expected)
    return report


def replay_log(
    path: Path, *, ecu_config: Path | None = None, controller: str | None = None
) -> ReplayReport:
    """Replay the log at ``path`` (read line by line: dbc.candump.read_log's one-line
    CandumpError on a malformed line; a RuntimeError naming the log if it was recorded in
    real time)."""
    try:
        return replay_messages(read_log(path), ecu_config=ecu_config, controller=controller)
    except RealTimeLogError as err:
        raise RealTimeLogError(f"{path}: {err}") from None


def sidecar(path: Path) -> dict[str, Any]:
    """The log's JSON sidecar (``LOG.json``), {} when there is none; a RuntimeError line
    when it is there but no JSON object."""
    meta = path.with_suffix(".json")
    if not meta.is_file():
        return {}
    try:
        value = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RuntimeError(f"{meta}: the log's sidecar is not readable JSON: {exc}") from None
    if not isinstance(value, dict):
        raise RuntimeError(
            f"{meta}: the log's sidecar must be a JSON object (scenario, controller, ...), "
            f"got a {type(value).__name__}"
        )
    unknown = sorted(set(value) - set(_SIDECAR_KEYS) - {"regenerate"})
    if unknown:
        raise RuntimeError(
            f"{meta}: unknown key {', '.join(map(repr, unknown))} (a sidecar has "
            f"{', '.join(_SIDECAR_KEYS)}, and a 'regenerate' note)"
        )
    for key, (ok, what) in _SIDECAR_KEYS.items():
        if key in value and not ok(value[key]):
            raise RuntimeError(f"{meta}: {key} must be {what}, got {value[key]!r}")
    return value


def _text_or_none(v: Any) -> bool:
    return v is None or (isinstance(v, str) and v != "")


#: what each sidecar key may hold (hil rehearse writes them; a hand-edited one is checked)
_SIDECAR_KEYS: dict[str, tuple[Any, str]] = {
    "scenario": (lambda v: isinstance(v, str) and v != "", "a scenario name or TOML path"),
    "controller": (
        lambda v: v is None or v in ("observer", "baseline", "oracle"),
        "observer, baseline, oracle or null",
    ),
    "seed": (
        lambda v: v is None or (isinstance(v, int) and not isinstance(v, bool) and v >= 0),
        "a whole number >= 0 or null",
    ),
    "duration_s": (
        lambda v: (
            v is None
            or (isinstance(v, int | float) and not isinstance(v, bool) and 0 < v < math.inf)
        ),
        "a number of seconds > 0 or null",
    ),
    "timing": (lambda v: v in ("lockstep", "realtime"), "lockstep or realtime"),
    "ecu_config": (_text_or_none, "an ECU TOML path or null"),
    "truck": (_text_or_none, "a truck name or TOML path or null"),
}


def regenerate(path: Path) -> Path:
    """Re-run the rehearsal the log's sidecar describes (scenario, truck, controller, ECU
    configuration, seed, duration) and overwrite the log; a sidecar that describes no
    lockstep run is refused before anything is touched."""
    from hil.rehearse import RehearsalConfig, rehearse

    meta = sidecar(path)
    if not meta:
        side = path.with_suffix(".json")
        raise RuntimeError(
            f"{side}: empty, it describes no run to regenerate"
            if side.is_file()
            else f"{path}: no sidecar {side} to regenerate from"
        )
    if meta.get("timing", "lockstep") != "lockstep":
        raise RuntimeError(
            f"{path.with_suffix('.json')}: timing {meta['timing']}: only a lockstep log can be "
            "regenerated (and replayed)"
        )
    ecu_config = meta.get("ecu_config")
    # a rehearsal's own log (OUT/candump.log beside its metrics, trace, ...): re-run the
    # rehearsal into OUT, so every file of it is replaced as a set, not the log alone
    in_place = path.name == "candump.log"
    # ... with its plots too when it had them (publish removes the old run's plots.png)
    plots = in_place and (path.parent / "plots.png").is_file()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = RehearsalConfig(
            out=path.parent if in_place else Path(tmp),
            scenario=meta.get("scenario", "tip_in_coast"),
            truck=meta.get("truck"),
            ecu_config=Path(ecu_config) if ecu_config else None,
            controller=meta.get("controller") or "observer",
            seed=meta.get("seed"),
            duration_s=meta.get("duration_s"),
            timing="lockstep",
            plots=plots,
        )
        rehearse(cfg)
        if not in_place:
            shutil.copyfile(Path(tmp) / "candump.log", path)
    return path


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "replay",
        help="replay a recorded lockstep candump log through the ECU and diff its outputs",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=Path, help="candump -L log recorded by `hil rehearse`")
    p.add_argument(
        "--ecu-config", type=Path, help="ECU TOML (default: the sidecar's, else bundled)"
    )
    p.add_argument(
        "--controller",
        choices=("observer", "baseline", "oracle"),
        help="controller the log was recorded with (default: the sidecar's, else configured)",
    )
    p.add_argument(
        "--regenerate",
        action="store_true",
        help="re-record the log from its JSON sidecar (after an intended behaviour change)",
    )
    p.set_defaults(func=_replay_cmd)


def _replay_cmd(args: argparse.Namespace) -> int:
    if args.regenerate:
        if args.ecu_config is not None or args.controller is not None:
            raise RuntimeError(
                "--regenerate re-records the run the log's sidecar describes: edit the sidecar "
                "rather than give --ecu-config or --controller"
            )
        print(f"regenerated {regenerate(args.log)}")
    meta = sidecar(args.log)
    if meta.get("timing", "lockstep") != "lockstep":
        raise RuntimeError(
            f"{args.log} was recorded in {meta['timing']} timing: only lockstep logs tie "
            "every ECU frame to a SimTick (record with --timing lockstep; `hil rerun` "
            "re-runs any log)"
        )
    controller = args.controller or meta.get("controller")
    ecu_config = args.ecu_config or (Path(meta["ecu_config"]) if meta.get("ecu_config") else None)
    try:
        report = replay_log(args.log, ecu_config=ecu_config, controller=controller)
    except ConfigError as err:
        if args.ecu_config is not None or ecu_config is None:
            raise
        # the path came from the sidecar, not the command line: say where it was written
        raise ConfigError(
            f"{args.log.with_suffix('.json')}: ecu_config {str(ecu_config)!r}: {err}"
        ) from None
    print(report.summary())
    return 0 if report.ok else 1
