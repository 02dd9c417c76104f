"""`hil bench --quick` plumbing: summary figures and the JSON line (on synthetic rows)."""

from __future__ import annotations

import argparse
import json

import pytest

from hil import quick


def _row(case: str, pp: dict[str, float], t90: float = 0.2) -> dict[str, object]:
    row: dict[str, object] = {"case": case}
    for key, _, _ in quick.CONTROLLER_RUNS:
        row[key] = {"pp_torque_nm": pp.get(key, pp["observer"]), "t90_s": t90}
    return row


def test_summary_figures() -> None:
    rows = [
        _row("a", {"baseline": 100.0, "observer": 30.0, "oracle": 28.0}),
        _row("b", {"baseline": 100.0, "observer": 60.0, "oracle": 50.0}),
    ]
    s = quick.summarise(rows)  # type: ignore[arg-type]
    assert s["pp_reduction_min"] == pytest.approx(0.4)
    assert s["pp_reduction_median"] == pytest.approx(0.55)
    assert s["t90_ratio_max"] == pytest.approx(1.0)
    assert s["size_error_beats_baseline"] is True
    assert s["oracle_gap_max"] == pytest.approx(0.2)


def test_run_prints_table_then_one_json_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = [_row("tip_in g10 40t", {"baseline": 100.0, "observer": 30.0, "oracle": 29.0})]
    fake = {
        "cases": rows,
        "summary": quick.summarise(rows),  # type: ignore[arg-type]
        "position_observer": {
            "nominal": {
                "rms_fraction_worst": 0.05,
                "rms_fraction_median": 0.04,
                "contact_delay_cycles_worst": 0.5,
            }
        },
        "size_observer": {
            "error_after_5_reversals": 0.02,
            "errors_per_contact": [0.02],
            "contacts_to_reconverge_after_wear_step": None,
        },
        "wall_s": 1.0,
    }
    monkeypatch.setattr(quick, "compare", lambda: fake)
    assert quick.run(argparse.Namespace(json=True)) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("case")
    assert json.loads(lines[-1])["summary"]["pp_reduction_min"] == pytest.approx(0.7)


def test_the_json_line_holds_no_infinity_or_nan(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The baseline's tip_out g10 15t never flags one rebound (contact delay inf): the
    line read `"contact_delay_cycles": Infinity`, which is no JSON (jq and every strict
    parser refuse it). Figures that are not finite are null, as on the results page."""
    rows = [_row("tip_out g10 15t", {"baseline": 100.0, "observer": 30.0, "oracle": 29.0})]
    rows[0]["baseline"]["contact_delay_cycles"] = float("inf")  # type: ignore[index]
    rows[0]["observer"]["t90_s"] = float("nan")  # type: ignore[index]
    fake = {
        "cases": rows,
        "summary": quick.summarise(rows),  # type: ignore[arg-type]
        "position_observer": {},
        "size_observer": {
            "error_after_5_reversals": None,
            "errors_per_contact": [],
            "contacts_to_reconverge_after_wear_step": None,
        },
        "wall_s": 1.0,
    }
    monkeypatch.setattr(quick, "compare", lambda: fake)
    assert quick.run(argparse.Namespace(json=True)) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]

    def refuse(name: str) -> None:
        raise ValueError(f"{name} is not JSON")

    case = json.loads(line, parse_constant=refuse)["cases"][0]
    assert case["baseline"]["contact_delay_cycles"] is None
    assert case["observer"]["t90_s"] is None
