"""bench/memory.py: the ECU's shell holds no more after thousands of cycles than before,
and the bench would see it if it did."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "memory.py"


@pytest.fixture(scope="module")
def memory() -> ModuleType:
    """The script, loaded once for the module (the conftest's loader is per test)."""
    spec = importlib.util.spec_from_file_location("bench_memory", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_memory"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def frames(memory: ModuleType) -> list[Any]:
    return memory.record_drive("load_reversals", duration_s=4.0)


def test_the_recorded_drive_is_the_plants_frames_with_a_tick_a_cycle(
    memory: ModuleType, frames: list[Any]
) -> None:
    from ecu.shell import parse_sim_tick

    ticks = [t for m in frames if (t := parse_sim_tick(m)) is not None]
    assert [t.cycle for t in ticks] == list(range(401))
    assert ticks[-1].end_of_run
    assert not any(m.arbitration_id & 0xFF == 0x5A for m in frames)  # none of the ECU's


def test_a_shell_that_keeps_something_every_cycle_is_caught(
    memory: ModuleType, frames: list[Any]
) -> None:
    from ecu.run_command import build_shell

    shell = build_shell(None, "observer")
    kept: list[object] = []
    step = shell.step

    def leaky_step(*args: Any, **kwargs: Any) -> Any:
        kept.append(object())  # one small object a cycle: 360 000 an hour
        return step(*args, **kwargs)

    shell.step = leaky_step
    out = memory.drive(frames, 0.5, 0.1, 0.1, shell=shell)
    assert out["cycles"] == 3000 and len(kept) == 3000
    assert out["blocks_per_hour"] > 100 * memory.MAX_BLOCKS_PER_HOUR
    assert not out["ok"]


def test_the_ecu_holds_nothing_more_cycle_by_cycle(memory: ModuleType, frames: list[Any]) -> None:
    """7.5 laps of the drive (3000 cycles) after a warm-up lap and a half: an object kept
    a cycle would be 2400 blocks here, the bench's hour-long runs see ~80 an hour."""
    out = memory.drive(frames, 0.5, 0.1, 0.1)
    first = next(c for c in out["checkpoints"] if c["minute"] >= 0.1)
    assert out["checkpoints"][-1]["blocks"] - first["blocks"] < 200
    assert out["checkpoints"][-1]["objects"] - first["objects"] < 50
