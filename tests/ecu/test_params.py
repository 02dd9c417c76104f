"""ECU parameters: bundled calibration, validation, the oracle is not configurable."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ecu.errors import ConfigError
from ecu.params import EcuParams, load_params, params_from_dict


def test_bundled_calibration_is_the_documented_default() -> None:
    assert load_params() == EcuParams()


def test_lumped_stiffness_is_series_of_propshaft_and_driveshafts() -> None:
    d = EcuParams().driveline
    k_p = d.propshaft_stiffness_nm_per_rad * d.final_drive_ratio**2
    expected = 1.0 / (1.0 / k_p + 1.0 / d.driveshaft_stiffness_nm_per_rad)
    assert math.isclose(d.lumped_stiffness_nm_per_rad, expected)


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        ({"driveline": {"engine_inertia_kgm2": -1.0}}, "engine_inertia_kgm2"),
        ({"driveline": {"nonsense": 1.0}}, "unknown key"),
        ({"wat": {}}, "unknown section"),
        ({"ecu": {"period_s": 0.0}}, "period_s"),
        ({"baseline": {"slow_rate_nm_per_s": "fast"}}, "must be a number"),
        ({"guards": {"divergence_cycles": 2.5}}, "whole number"),
        ({"position_observer": {"detect_contact_by_likelihood": 1}}, "true or false"),
    ],
)
def test_invalid_documents_name_the_key(doc: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        params_from_dict(doc, "test.toml")  # type: ignore[arg-type]


def test_oracle_cannot_be_selected_from_configuration(tmp_path: Path) -> None:
    f = tmp_path / "ecu.toml"
    f.write_text('[ecu]\ncontroller = "oracle"\n')
    with pytest.raises(ConfigError, match="evaluation-only"):
        load_params(f)


def test_baseline_selectable_and_overrides_apply(tmp_path: Path) -> None:
    f = tmp_path / "ecu.toml"
    f.write_text('[ecu]\ncontroller = "baseline"\n[baseline]\ntip_in_slow_time_s = 0.08\n')
    p = load_params(f)
    assert p.controller == "baseline"
    assert p.baseline.tip_in_slow_time_s == 0.08


def test_unreadable_and_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_params(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[ecu\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_params(bad)
