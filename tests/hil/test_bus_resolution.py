"""The in-process loop hands the ECU the torques the bus carries, bit for bit.

EEC1 carries the actual engine torque in 0.125 % steps (SPN 513 + SPN 4154) or, from an
engine without SPN 4154, in 1 % steps; the driver's demand in 1 % steps. The acceptance
figures come from the in-process loop, so it must round exactly as the plant node's
encoder, the decoder and the ECU shell do.
"""

from __future__ import annotations

import pytest

from dbc.codec import (
    Eec1Record,
    SignalStatus,
    actual_torque_pct_as_sent,
    create_eec1,
    ecu_decoder,
    split_actual_torque_pct,
)
from ecu.shell import InputParser
from hil.closed_loop import ecu_inputs_from
from plant_sim.node import NodeConfig, PlantNode
from plant_sim.params import load_truck
from plant_sim.plant import with_overrides
from plant_sim.scenario import load_scenario


@pytest.mark.parametrize("hi_res", [True, False])
def test_a_tip_in_reads_the_same_torques_in_process_and_through_the_bus(hi_res: bool) -> None:
    scenario = load_scenario("tip_in_coast")
    truck = with_overrides(
        load_truck("default_40t"), engine={"sends_high_resolution_torque": hi_res}
    )
    direct, via_bus = scenario.build_plant(truck), scenario.build_plant(truck)
    node = PlantNode(scenario, via_bus, None, NodeConfig(), record_trace=False)
    full = truck.clutch.max_torque_nm
    steps = round(0.01 / direct.dt_s)
    off_grid = 0
    for cycle in range(150):  # 1.5 s: the tip-in's torque rise and its settling
        mine = ecu_inputs_from(direct, None)
        decoder = ecu_decoder()
        for frame in node.frames(cycle):
            decoder.update_message(frame, 0.0)
        theirs = InputParser(decoder, truck.engine.reference_torque_nm).inputs(0.0)
        assert mine.engine_torque_nm == theirs.engine_torque_nm, cycle
        assert mine.demand_torque_nm == theirs.demand_torque_nm, cycle
        assert mine.engine_torque_nm is not None
        step = 3.0 if hi_res else 24.0
        assert mine.engine_torque_nm / step == pytest.approx(round(mine.engine_torque_nm / step))
        off_grid += mine.engine_torque_nm % 24.0 != 0.0
        for plant in (direct, via_bus):
            for _ in range(steps):
                scenario.apply(plant)
                plant.step(full)
    # the eighths are really used: most rising-torque cycles fall between whole percents
    assert (off_grid > 50) == hi_res


@pytest.mark.parametrize(
    ("pct", "whole", "eighths"),
    [
        (10.0, 10.0, 0.0),
        (10.06, 10.0, 0.0),  # rounds to the nearest eighth
        (10.07, 10.0, 0.125),
        (10.99, 11.0, 0.0),  # 10.9375+ rounds up into the next whole percent
        (-6.25, -7.0, 0.75),  # SPN 513 rounds down: -7 % + 0.75 %
        (-0.01, 0.0, 0.0),
        (-125.3, -125.0, 0.0),  # clipped to SPN 513's range
        (130.0, 125.0, 0.0),
    ],
)
def test_spn_513_carries_the_whole_percent_below_and_spn_4154_the_eighths(
    pct: float, whole: float, eighths: float
) -> None:
    assert split_actual_torque_pct(pct) == (whole, eighths)
    frame = create_eec1(
        driver_demand_torque_pct=0.0, actual_engine_torque_pct=pct, engine_speed_rpm=900.0
    )
    decoder = ecu_decoder()
    decoder.update_message(frame, 0.0)
    rec = decoder.read(Eec1Record, 0.0)
    assert rec.actual_engine_torque_pct.value == whole
    assert rec.actual_engine_torque_hi_res_pct.value == eighths
    assert actual_torque_pct_as_sent(pct) == whole + eighths


def test_an_engine_without_spn_4154_sends_it_as_not_available_and_rounds_to_1_percent() -> None:
    frame = create_eec1(
        driver_demand_torque_pct=0.0,
        actual_engine_torque_pct=-6.25,
        engine_speed_rpm=900.0,
        high_resolution=False,
    )
    assert frame.data[0] >> 4 == 0xF  # all ones
    decoder = ecu_decoder()
    decoder.update_message(frame, 0.0)
    rec = decoder.read(Eec1Record, 0.0)
    assert rec.actual_engine_torque_hi_res_pct.status is SignalStatus.NOT_AVAILABLE
    assert rec.actual_engine_torque_pct.value == -6.0  # half to even on the raw value
    parsed = InputParser(decoder, 2400.0).inputs(0.0)
    assert parsed.engine_torque_nm == pytest.approx(-144.0)
    assert actual_torque_pct_as_sent(-6.25, high_resolution=False) == -6.0


def test_an_invalid_spn_4154_leaves_the_ecu_with_spn_513_alone() -> None:
    frame = create_eec1(
        driver_demand_torque_pct=0.0, actual_engine_torque_pct=20.5, engine_speed_rpm=900.0
    )
    data = bytearray(frame.data)
    data[0] = (data[0] & 0x0F) | (0x9 << 4)  # raw 9: outside 0..7 (0.875 %)
    frame.data = data
    decoder = ecu_decoder()
    decoder.update_message(frame, 0.0)
    rec = decoder.read(Eec1Record, 0.0)
    assert rec.actual_engine_torque_hi_res_pct.value is None
    assert rec.actual_engine_torque_hi_res_pct.status is SignalStatus.OUT_OF_RANGE
    assert InputParser(decoder, 2400.0).inputs(0.0).engine_torque_nm == pytest.approx(480.0)
