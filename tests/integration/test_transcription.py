"""Transcriptions: named stage-wise layout, agreement between DMS and DC, bounds, soft constraints."""

from __future__ import annotations

import numpy as np
import pytest

from crazympc.dynamics import STATE, hover_state
from crazympc.errors import ConfigError
from crazympc.solvers.ipopt import IpoptOptions, IpoptSolver
from crazympc.transcription import DirectCollocation, MultipleShooting, VectorLayout
from tests.conftest import seed_ocp

X0 = hover_state((0.0, 0.0, 0.5))
X_REF = hover_state((-0.3, 0.3, 0.6))


def _solve(nlp, x0=X0, x_ref=X_REF, tol=1e-8):
    return IpoptSolver(nlp, IpoptOptions(tol=tol)).solve(nlp.parameters(x0, x_ref), nlp.initial_guess(x0))


def test_layout_get_set_shift_by_name():
    lay = VectorLayout()
    for k in range(3):
        lay.add("x", k, 2)
        lay.add("u", k, 1)
    v = np.zeros(lay.size)
    lay.set(v, "x", np.array([[1, 2], [3, 4], [5, 6]]))
    lay.set(v, "u", np.array([7.0]))
    assert v.tolist() == [1, 2, 7, 3, 4, 7, 5, 6, 7]
    shifted = lay.shift(v)
    assert lay.get(shifted, "x").tolist() == [[3, 4], [5, 6], [5, 6]]
    with pytest.raises(KeyError, match="no block named 'z'"):
        lay.get(v, "z")


@pytest.mark.parametrize("transcription", [MultipleShooting(N=5, h=0.05), DirectCollocation(N=5, h=0.05, degree=3)])
@pytest.mark.parametrize("soft", [False, True])
def test_variables_are_ordered_stage_by_stage(seed_dynamics, transcription, soft):
    nlp = transcription.transcribe(seed_ocp(seed_dynamics, soft=soft))
    for layout in (nlp.w_layout, nlp.g_layout):
        stages = [b.stage for b in layout.blocks]
        assert stages == sorted(stages)
        assert sum(b.size for b in layout.blocks) == layout.size
    assert nlp.w_layout.size == nlp.w.numel() and nlp.g_layout.size == nlp.g.numel()
    # every interval's gap/continuity constraint closes its stage
    closing = [b.name for b in nlp.g_layout.blocks if b.name in ("gap", "continuity")]
    assert len(closing) == 5


def test_results_are_read_by_name(seed_dynamics):
    ocp = seed_ocp(seed_dynamics)
    dms = _solve(MultipleShooting(N=10, h=0.05).transcribe(ocp))
    dc = _solve(DirectCollocation(N=10, h=0.05, degree=3).transcribe(ocp))
    assert dms.x.shape == (11, 13) and dms.u.shape == (10, 4) and dms.xc is None
    assert dc.xc.shape == (10, 3, 13)
    np.testing.assert_allclose(dms.x[0], X0, atol=1e-8)
    # the collocation states lie on the state polynomial between the nodes
    assert np.all(np.abs(dc.xc[:, :, 2] - 0.55) < 0.2)
    assert dc.nlp.node_times["xc"].shape == (10, 3)


def test_collocation_path_constraints_hold_at_collocation_points(seed_dynamics):
    ocp = seed_ocp(seed_dynamics)
    sol = _solve(DirectCollocation(N=10, h=0.05, degree=2).transcribe(ocp), x_ref=hover_state((-0.9, 0.9, 0.9)))
    assert sol.success
    bounded = np.isfinite(ocp.x_max)
    assert np.all(sol.xc[:, :, bounded] <= ocp.x_max[bounded] + 1e-7)
    assert np.all(sol.xc[:, :, bounded] >= ocp.x_min[bounded] - 1e-7)
    # the rate bound is active somewhere: the constraint matters
    assert np.abs(sol.xc[:, :, STATE.w]).max() == pytest.approx(0.5, abs=1e-5)


def test_dms_and_dc_converge_to_each_other_as_n_grows(seed_dynamics):
    # Same OCP (integral cost), fixed 1 s horizon: the difference of the state trajectories at
    # common times shrinks as N grows, as does the difference of the optimal costs.
    ocp = seed_ocp(seed_dynamics, cost_scaling="per_second")
    state_gap, cost_gap = [], []
    for N in (10, 20, 40):
        dms = _solve(MultipleShooting(N=N, h=1.0 / N).transcribe(ocp), tol=1e-10)
        dc = _solve(DirectCollocation(N=N, h=1.0 / N, degree=2).transcribe(ocp), tol=1e-10)
        assert dms.success and dc.success
        every = N // 10
        state_gap.append(np.abs(dms.x[::every] - dc.x[::every]).max())
        cost_gap.append(abs(dms.cost - dc.cost))
    assert state_gap[0] > state_gap[1] > state_gap[2]
    assert state_gap[2] < 0.25 * state_gap[0]
    assert cost_gap[0] > cost_gap[1] > cost_gap[2]


def test_the_initial_state_is_not_boxed(seed_dynamics):
    # docs/model.md pitfall: the plant may land 1e-7 outside a rate bound; x0 is fixed by an
    # equality and must not carry the path box, or IPOPT reports the NLP infeasible.
    x0 = X0.copy()
    x0[STATE.w] = (0.5 + 1e-7, 0.0, 0.0)
    sol = _solve(MultipleShooting(N=10, h=0.05).transcribe(seed_ocp(seed_dynamics)), x0=x0)
    assert sol.success


@pytest.mark.parametrize("transcription", [MultipleShooting(N=10, h=0.05), DirectCollocation(N=10, h=0.05)])
def test_soft_bounds_are_exact_when_the_hard_problem_is_feasible(seed_dynamics, transcription):
    hard = _solve(transcription.transcribe(seed_ocp(seed_dynamics)))
    soft = _solve(transcription.transcribe(seed_ocp(seed_dynamics, soft=True)))
    assert hard.success and soft.success
    np.testing.assert_allclose(soft.u, hard.u, atol=1e-4)
    assert soft.slack.max() < 1e-6


def test_soft_bounds_keep_an_infeasible_problem_solvable(seed_dynamics):
    # Falling at 3.5 m/s, the vehicle (at most ~9 m/s^2 of net upward acceleration) cannot be back
    # inside the 3 m/s bound at the next node 0.01 s later.
    x0 = X0.copy()
    x0[STATE.v] = (0.0, 0.0, -3.5)
    tr = MultipleShooting(N=10, h=0.01)
    hard = _solve(tr.transcribe(seed_ocp(seed_dynamics)), x0=x0)
    soft = _solve(tr.transcribe(seed_ocp(seed_dynamics, soft=True)), x0=x0)
    assert not hard.success and hard.status == "Infeasible_Problem_Detected", hard.status
    assert soft.success and soft.slack.max() > 0.1


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: MultipleShooting(N=0), "N must be a positive integer"),
        (lambda: MultipleShooting(N=20, h=-0.01), "h must be a positive"),
        (lambda: MultipleShooting(N=20, substeps=0), "substeps must be a positive integer"),
        (lambda: DirectCollocation(degree=7), "degree must be an integer 1..5"),
        (lambda: DirectCollocation(scheme="trapezoid"), "scheme must be one of"),
    ],
)
def test_bad_transcription_settings(make, message):
    with pytest.raises(ConfigError, match=message):
        make()


def test_bad_parameters_name_the_problem(seed_dynamics):
    nlp = MultipleShooting(N=5, h=0.05).transcribe(seed_ocp(seed_dynamics))
    bad = X0.copy()
    bad[2] = np.nan
    with pytest.raises(ConfigError, match="x0 must be finite"):
        nlp.parameters(bad, X_REF)
    with pytest.raises(ConfigError, match=r"x_ref must have shape \(13,\)"):
        nlp.parameters(X0, X_REF[:12])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"R": np.full(5, 1e-2)}, r"ocp.R must have 4 entries"),  # erratum 9: R has 4 entries
        ({"R": np.zeros(4)}, r"ocp.R weights must be > 0"),
        ({"Q": -np.ones(13)}, r"ocp.Q weights must be finite and >= 0"),
        ({"u_max": np.full(4, 15.0)}, r"do not contain the hover input"),
        ({"u_max": np.full(4, 30.0)}, r"exceed the physical range"),
    ],
)
def test_bad_ocp_values(seed_dynamics, change, message):
    with pytest.raises(ConfigError, match=message):
        seed_ocp(seed_dynamics, **change)


@pytest.mark.parametrize("soft", [False, True])
def test_condensed_and_full_collocation_give_the_same_solution(seed_dynamics, soft):
    ocp = seed_ocp(seed_dynamics, soft=soft)
    x_ref = hover_state((-0.5, 0.5, 0.5))
    full = _solve(DirectCollocation(N=10, h=0.05).transcribe(ocp), x_ref=x_ref, tol=1e-10)
    cond_nlp = DirectCollocation(N=10, h=0.05, condensed=True).transcribe(ocp)
    cond = _solve(cond_nlp, x_ref=x_ref, tol=1e-10)
    assert full.success and cond.success
    assert cond_nlp.shooting is not None and "xc" not in cond_nlp.w_layout.names()
    np.testing.assert_allclose(cond.u, full.u, atol=1e-7)
    np.testing.assert_allclose(cond.x, full.x, atol=1e-8)
    assert cond.cost == pytest.approx(full.cost, rel=1e-9)
