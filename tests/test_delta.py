"""The delta robot of paper V.B: sizes, initial state, statics, tracking, workspace limit."""
import numpy as np
import pytest

from sioc.compiled import consistent_initial_state
from sioc.controllers.references import Helix
from sioc.errors import ModelError
from sioc.reproduce.delta import (holding_torques, holding_torques_virtual_work, reachable_until,
                                    run_delta_ioc)
from sioc.experiments.metrics import iteration_histogram
from sioc.robots import DELTA_TABLE_III, delta_robot


def test_sizes_and_dof(delta_tr, delta_paper):
    assert (delta_paper.sizes.n, delta_paper.sizes.s, delta_paper.sizes.dof) == (49, 40, 9)
    assert (delta_tr.sizes.n, delta_tr.sizes.s, delta_tr.sizes.dof) == (49, 46, 3)
    assert delta_tr.sizes.m == 3 and delta_tr.sizes.r == 3
    with pytest.raises(ModelError, match="variant"):
        delta_robot(variant="hexa")


def test_reconstruction_closes_exactly_and_matches_table_iii(delta_tr):
    m = delta_tr.model
    assert np.abs(np.array(delta_tr.constraints(m.exact_q0, 0.0))).max() < 1e-14
    table = DELTA_TABLE_III.copy(); table[4, 2] = 0.26
    exact = m.exact_q0.reshape(7, 7)
    assert np.abs(exact[:, :3] - table[:, :3]).max() < 6e-4          # positions to rounding
    e = exact[:, 3:]; et = table[:, 3:] / np.linalg.norm(table[:, 3:], axis=1, keepdims=True)
    assert np.abs(np.abs(np.sum(e * et, axis=1)) - 1).max() < 1e-6    # same orientations
    assert np.allclose(np.array(delta_tr.output(m.exact_q0)).ravel(), [0, 0, 0.3 * np.sqrt(3)], atol=1e-12)


def test_table_iii_q0_projected(delta_paper):
    st = consistent_initial_state(delta_paper)
    assert 1e-4 < st.q_correction < 5e-3          # rounded digits of Table III
    assert np.abs(np.array(delta_paper.constraints(st.q, 0.0))).max() < 1e-12


def test_holding_torques_match_virtual_work(delta_tr):
    st = consistent_initial_state(delta_tr)
    u, resid = holding_torques(delta_tr, st.q)
    assert resid < 1e-10
    u_vw = holding_torques_virtual_work(delta_tr, st.q)
    assert np.allclose(u, u_vw, rtol=1e-6, atol=1e-6)
    assert np.all(u > 0)     # lifting torques hold the platform against -Z gravity


def test_paper_variant_has_no_static_equilibrium(delta_paper):
    """Why the paper variant tips over: gravity has components on the unactuated
    platform rotations that the three hinge torques cannot balance."""
    st = consistent_initial_state(delta_paper)
    _, resid = holding_torques(delta_paper, st.q)
    assert resid > 0.1


def test_helix_tracking_short(delta_tr):
    res = run_delta_ioc(delta_tr, t_final=2.0)
    assert res.status == "completed"
    w = res.t >= 1.0
    assert np.linalg.norm(res.error[w], axis=1).max() < 1e-4
    assert np.all(np.abs(res.u) <= 200.0)
    assert set(iteration_histogram(res, 1.0)) == {3}      # Fig 6: 3 iterations after 1 s
    assert np.nanmax(res.phi_max) < 1e-9


def test_workspace_limit_is_a_clear_condition(delta_tr):
    st = consistent_initial_state(delta_tr)
    t_lim = reachable_until(delta_tr, Helix(), st.q, 25.0, dt=0.05)
    assert 18.5 < t_lim < 19.5
    # a reference starting outside the workspace is refused at once, without a Newton failure
    res = run_delta_ioc(delta_tr, t_final=0.1, stop_at=0.05)
    assert res.status == "failed" and "WorkspaceError" in res.message and "0.05" in res.message
