"""The plant's compiled kernels against the numpy products they replace."""

from __future__ import annotations

import numpy as np

from plant_sim import plant as plant_mod
from plant_sim.scenario import load_scenario


def _plant() -> plant_mod.Plant:
    scenario = load_scenario("tip_in_coast")
    return scenario.build_plant(scenario.load_truck())


def test_a_chunk_is_the_flow_of_state_and_inputs_and_its_event_test() -> None:
    p = _plant()
    m = p._model
    flow = m.flow_matrices(p.mode)[0]
    g_mat = m.event_functions(p.mode)[0]
    g_off = p._event_offsets(p.mode)
    x1 = np.empty(plant_mod.N_STATES)
    z = np.concatenate([p.x, p._u])
    assert plant_mod._chunk_kernel(flow, p.x, p._u, g_mat, g_off, x1)
    np.testing.assert_allclose(x1, flow @ z, rtol=1e-13, atol=1e-12)
    assert (g_mat @ x1 + g_off >= 0.0).all()
    # an offset that puts one event function below zero: the test says so
    for row in range(g_mat.shape[0]):
        shifted = g_off.copy()
        shifted[row] = -(g_mat[row] @ x1) - 1e-9
        assert not plant_mod._chunk_kernel(flow, p.x, p._u, g_mat, shifted, x1)


def test_the_torque_rows_are_their_dot_products_and_compiled_at_import() -> None:
    p = _plant()
    r_gb, r_p, r_d = p._model.rows
    got = plant_mod._rows_kernel(r_gb, r_p, r_d, p.x)
    np.testing.assert_allclose(got, [r_gb @ p.x, r_p @ p.x, r_d @ p.x], rtol=1e-13)
    for kernel in (plant_mod._chunk_kernel, plant_mod._rows_kernel):
        assert len(kernel.signatures) == 1  # compiled at import: no step waits for it
    p.step(1000.0)
    for kernel in (plant_mod._chunk_kernel, plant_mod._rows_kernel):
        assert len(kernel.signatures) == 1
