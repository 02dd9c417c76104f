"""deploy/backlash-ecu.service: keys where systemd reads them, ExecStart as `ecu run` takes it."""

from __future__ import annotations

import configparser
import shlex
from pathlib import Path

from ecu.cli import build_parser

UNIT = Path(__file__).resolve().parents[2] / "deploy" / "backlash-ecu.service"

#: systemd.unit(5) keys that belong in [Unit]; in [Service] systemd knows only the legacy
#: StartLimitInterval= / StartLimitBurst= spellings and ignores the rest as unknown
UNIT_SECTION_KEYS = ("StartLimitIntervalSec", "StartLimitBurst", "StartLimitAction")


def _unit() -> configparser.ConfigParser:
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    parser.optionxform = str  # type: ignore[assignment,method-assign]  # keys are case-sensitive
    parser.read_string(UNIT.read_text(encoding="utf-8"))
    return parser


def test_the_start_limit_is_in_the_unit_section() -> None:
    """docs/deployment.md: "at most 5 starts in 30 s". StartLimitIntervalSec= in [Service]
    is an unknown key to systemd: the limit was its default 5 starts in 10 s, which a
    1 s restart after a start of a few seconds never reaches: a crash loop for ever."""
    unit = _unit()
    for key in UNIT_SECTION_KEYS:
        assert key not in unit["Service"], f"{key}= is a [Unit] key"
    assert unit["Unit"]["StartLimitIntervalSec"] == "30s"
    assert unit["Unit"]["StartLimitBurst"] == "5"


def test_exec_start_is_an_ecu_run_command_line_matching_the_unit() -> None:
    """ExecStart parses as `ecu run` (so the service does not fail on a usage error), asks
    for the real-time priority the unit grants, keeps its adaptation file in the unit's
    StateDirectory and refuses an incomplete calibration."""
    service = _unit()["Service"]
    argv = shlex.split(service["ExecStart"].replace("\\\n", " "))
    assert argv[0] == "/opt/backlash-ecu/.venv/bin/ecu"
    args = build_parser().parse_args(argv[1:])
    assert args.command == "run" and args.timing == "realtime"
    assert args.rt_priority == int(service["CPUSchedulingPriority"])
    assert args.rt_priority <= int(service["LimitRTPRIO"])
    assert args.mlock and service["LimitMEMLOCK"] == "infinity"
    state = Path("/var/lib") / service["StateDirectory"]
    assert args.adaptation is not None and args.adaptation.parent == state
    # a vehicle's calibration is complete: none of its keys falls back to the bench truck's
    assert args.ecu_config is not None and args.complete_calibration
    assert service["RestartPreventExitStatus"] == "3"
