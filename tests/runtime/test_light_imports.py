"""The orchestrators start without the ECU core, and the packages' names load on use.

In the software-emulated SocketCAN guest each process's imports cost minutes
(docs/socketcan-guest.md): ``import ecu.core`` (filterpy, scipy.stats) took 88 s there.
pytest and ``hil rehearse`` never step an ECU, so they must not pay for it; ``ecu`` and
``plant_sim`` load their public names on first use (PEP 562) for that.
"""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

#: What an orchestrator imports: ``hil rehearse``/``hil demo`` (CLI and metrics) and the
#: frame parsing the rehearsal's recorder shares with the ECU shell.
ORCHESTRATOR = "hil.cli, hil.rehearse, hil.metrics, ecu.shell, ecu.signals, plant_sim.errors"


def test_an_orchestrator_imports_neither_filterpy_nor_scipy_stats() -> None:
    code = (
        f"import sys, {ORCHESTRATOR}\n"
        "heavy = sorted(m for m in ('ecu.core', 'filterpy', 'scipy.stats') if m in sys.modules)\n"
        "print(','.join(heavy))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    assert proc.stdout.strip() == "", f"{ORCHESTRATOR} imported {proc.stdout.strip()}"


@pytest.mark.parametrize("package", ["ecu", "plant_sim"])
def test_every_public_name_loads_from_its_module(package: str) -> None:
    pkg = importlib.import_module(package)
    exports = pkg._EXPORTS
    assert sorted(pkg.__all__) == sorted(exports)
    for name, module in exports.items():
        value = getattr(pkg, name)
        assert value is getattr(importlib.import_module(module), name), name
        assert name in dir(pkg)


@pytest.mark.parametrize("package", ["ecu", "plant_sim"])
def test_an_unknown_name_is_a_clear_attribute_error(package: str) -> None:
    pkg = importlib.import_module(package)
    with pytest.raises(AttributeError, match=f"module '{package}' has no attribute 'Ecuu'"):
        _ = pkg.Ecuu
