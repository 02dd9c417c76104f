"""The ECU core is pure: no bus, clock, environment or plant imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

CORE = [
    "errors", "limits", "params", "model", "kalman", "position_observer", "size_observer",
    "model_bank", "spike_guard", "inertia",
    "controllers", "supervisor", "signals", "evaluation", "core", "__init__",
]  # fmt: skip
FORBIDDEN = {"can", "cantools", "time", "os", "plant_sim", "hil", "dbc", "random"}
ROOT = Path(__file__).resolve().parents[2] / "ecu"


@pytest.mark.parametrize("module", CORE)
def test_core_module_imports_nothing_impure(module: str) -> None:
    tree = ast.parse((ROOT / f"{module}.py").read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        else:
            continue
        for name in names:
            assert name.split(".")[0] not in FORBIDDEN, f"ecu/{module}.py imports {name}"
