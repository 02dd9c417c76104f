"""bench/step_instructions.py: the arithmetic around the two cachegrind processes (the
processes themselves take minutes under valgrind and are run by hand, docs/ecu.md)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest


def test_the_step_count_is_the_two_processes_difference_over_the_steps(
    bench_script: Callable[[str], ModuleType], monkeypatch: pytest.MonkeyPatch
) -> None:
    mod = bench_script("step_instructions")
    seen: list[str] = []
    caches: list[Path] = []

    def compile_kernels(numba_cache: Path) -> None:
        assert not seen  # before either counted process
        caches.append(numba_cache)

    def fake(inputs: Path, mode: str, out: Path, numba_cache: Path) -> int:
        seen.append(mode)
        assert inputs.stat().st_size > 0  # the recorded inputs reach the processes
        assert caches == [numba_cache]  # ... and the kernels compiled for valgrind's CPU
        return 5_000_000_000 + (1600 * 700_000 if mode == "step" else 0)

    monkeypatch.setattr(mod, "_compile", compile_kernels)
    monkeypatch.setattr(mod, "_instructions", fake)
    monkeypatch.setattr(mod.shutil, "which", lambda name: "/usr/bin/valgrind")
    r = mod.measure("load_reversals")
    assert sorted(seen) == ["build", "step"]
    assert r["steps"] == 1600
    assert r["instructions_per_step"] == 700_000
    assert r["wall_us_per_step"] > 0
    assert r["instructions_per_us"] == pytest.approx(700_000 / r["wall_us_per_step"], rel=1e-2)


def test_without_valgrind_it_says_so_in_one_line(
    bench_script: Callable[[str], ModuleType], monkeypatch: pytest.MonkeyPatch
) -> None:
    mod = bench_script("step_instructions")
    monkeypatch.setattr(mod.shutil, "which", lambda name: None)
    with pytest.raises(SystemExit, match="valgrind not found"):
        mod.measure("load_reversals")
