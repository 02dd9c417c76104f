"""Shared helpers for the hil tests."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load_bench_script(name: str) -> ModuleType:
    """``bench/<name>.py`` (a script, not a package module) loaded as a module, registered
    as ``bench_<name>`` while it runs (dataclasses look their module up in sys.modules)."""
    module_name = f"bench_{name}"
    spec = importlib.util.spec_from_file_location(module_name, ROOT / "bench" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def bench_script() -> Callable[[str], ModuleType]:
    """Loads a bench script by name: ``bench_script("engine_torque_shapes")``."""
    return _load_bench_script
