"""The project's Riccati QP (``solver.qp_method = 'riccati'``, ``c/cmpc_qp_riccati.c``) against HPIPM.

Both solve the same stage-wise QP exactly (HPIPM to a tight tolerance), so their steps must agree; the
Riccati QP's failures must be reported as the glue's statuses, and a closed loop flown with it must
reach the set-point as HPIPM's does.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.controller import ControllerOptions, NmpcController
from crazympc.dynamics import hover_state
from crazympc.errors import ConfigError
from crazympc.runner import simulate
from crazympc.solvers import CompileOptions, RtiSolver, SqpOptions
from crazympc.solvers.hpipm_qp import HpipmOcpQp
from crazympc.solvers.stage_functions import stage_functions
from crazympc.transcription import DirectCollocation, MultipleShooting
from tests.conftest import seed_ocp
from tests.integration.test_rti_core import _recorded_sequence

#: HPIPM solved to this tolerance is the reference (its interior point then stops within ~1e-11).
TIGHT = dict(qp_tol=1e-10, rti_qp_tol=1e-10, qp_iter_max=500)


@pytest.fixture(scope="module")
def cache():
    return CompileOptions()


def _dense_solution(nlp, qp) -> tuple[np.ndarray, np.ndarray]:
    """The QP that ``qp`` (an :class:`HpipmOcpQp` with X, U, P, PN, x0 loaded) holds, assembled in
    numpy from the stage functions and solved by qpOASES (a dense active-set method: exact): dX, dU."""
    ocp, N, nx, nu = nlp.ocp, nlp.N, nlp.ocp.nx, nlp.ocp.nu
    stage, term = stage_functions(nlp)[:2]
    idx, soft = ocp.bounded_states, ocp.soft
    nb = len(idx)
    nz = N * (nx + nu) + (2 * N * nb if soft else 0)  # [dx_1..dx_N, du_0..du_N-1, s_lo, s_up]
    iu = lambda k: N * nx + k * nu  # noqa: E731
    ix = lambda k: (k - 1) * nx  # noqa: E731  (k >= 1)
    Hd, gd = np.zeros((nz, nz)), np.zeros(nz)
    Aeq, beq = np.zeros((N * nx, nz)), np.zeros(N * nx)
    lbz, ubz = np.full(nz, -np.inf), np.full(nz, np.inf)
    dx0 = qp.x0 - qp.X[0]
    for k in range(N):
        A, B, b, H, g = (np.asarray(v) for v in stage(qp.X[k], qp.U[k], qp.X[k + 1], qp.P[k], np.zeros(nx))[:5])
        cols = list(range(iu(k), iu(k) + nu)) if k == 0 else [*range(ix(k), ix(k) + nx), *range(iu(k), iu(k) + nu)]
        Hk, gk = (H[nx:, nx:], g[nx:, 0]) if k == 0 else (H, g[:, 0])
        Hd[np.ix_(cols, cols)] += Hk
        gd[cols] += gk
        if k == 0:  # the fixed dx_0's terms
            gd[cols] += H[nx:, :nx] @ dx0
        rows = slice(k * nx, (k + 1) * nx)
        Aeq[rows, ix(k + 1) : ix(k + 1) + nx] = np.eye(nx)
        Aeq[rows, iu(k) : iu(k) + nu] = -B
        if k > 0:
            Aeq[rows, ix(k) : ix(k) + nx] = -A
        beq[rows] = b[:, 0] + (A @ dx0 if k == 0 else 0)
        lbz[iu(k) : iu(k) + nu] = ocp.u_min - qp.U[k]
        ubz[iu(k) : iu(k) + nu] = ocp.u_max - qp.U[k]
    HN, gN = (np.asarray(v) for v in term(qp.X[N], qp.PN))
    Hd[ix(N) : ix(N) + nx, ix(N) : ix(N) + nx] += HN
    gd[ix(N) : ix(N) + nx] += gN[:, 0]
    rows_lo, rows_up = [], []
    for k in range(1, N + 1):
        for j, i in enumerate(idx):
            lo, up = ocp.x_min[i] - qp.X[k, i], ocp.x_max[i] - qp.X[k, i]
            if soft is None:
                lbz[ix(k) + i], ubz[ix(k) + i] = lo, up
                continue
            s = N * (nx + nu) + 2 * ((k - 1) * nb + j)  # this row's lower and upper slacks
            for side, bound in ((0, lo), (1, up)):
                Hd[s + side, s + side] = 2 * soft.l2
                gd[s + side] = soft.l1
                lbz[s + side] = 0.0
                r = np.zeros(nz)
                r[ix(k) + i] = 1.0
                r[s + side] = 1.0 if side == 0 else -1.0  # x + s_lo >= lo, x - s_up <= up
                (rows_lo if side == 0 else rows_up).append((r, bound))
    ineq = [(r, b, np.inf) for r, b in rows_lo] + [(r, -np.inf, b) for r, b in rows_up]
    Aall = np.vstack([Aeq, *([np.array([r for r, _, _ in ineq])] if ineq else [])])
    lba = np.concatenate([beq, [lo for _, lo, _ in ineq]])
    uba = np.concatenate([beq, [up for _, _, up in ineq]])
    solver = ca.conic("exact", "qpoases", {"h": ca.DM(Hd).sparsity(), "a": ca.DM(Aall).sparsity()},
                      {"printLevel": "none", "error_on_fail": True, "nWSR": 100000})  # fmt: skip
    z = np.asarray(solver(h=Hd, g=gd, a=Aall, lba=lba, uba=uba, lbx=lbz, ubx=ubz)["x"]).ravel()
    dX = np.vstack([dx0, z[: N * nx].reshape(N, nx)])
    return dX, z[N * nx : N * (nx + nu)].reshape(N, nu)


@pytest.mark.parametrize("soft", [False, True], ids=["hard", "soft"])
def test_the_riccati_qp_solves_every_qp_of_a_closed_loop_as_hpipm_does(seed_dynamics, cache, soft, tmp_path):
    """Every QP of a 30-step closed loop (a set-point, a second one, then references that change every
    step): the RTI, flown with HPIPM, hands each prepared QP to the Riccati QP as well."""
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics, soft=soft))
    ref = NmpcController(nlp, RtiSolver(nlp, SqpOptions(compile=cache, rti_core=False, **TIGHT)), ControllerOptions())
    riccati = HpipmOcpQp(nlp, SqpOptions(compile=cache, qp_method="riccati"))
    hpipm = ref.solver.qp
    diffs, exact, active = [], [], 0
    step = hpipm.step

    def compare_then_step(correction: float = 0.0) -> int:
        nonlocal active
        for name in ("X", "U", "P", "PN", "x0"):
            getattr(riccati, name)[:] = getattr(hpipm, name)
        solved = riccati.prepare() and riccati.feedback() == 0
        if hpipm.feedback() == 0:  # else HPIPM's iteration limit or minimum step: no reference
            assert solved, f"QP {len(diffs)}: HPIPM solved it, the Riccati QP's status {riccati.stats[0]}"
            diffs.append(max(np.abs(riccati.dU - hpipm.dU).max(), np.abs(riccati.dX - hpipm.dX).max()))
            if len(diffs) % 6 == 1:  # every sixth QP also against the dense active-set solution
                dX, dU = _dense_solution(nlp, hpipm)
                exact.append(max(np.abs(riccati.dU - dU).max(), np.abs(riccati.dX - dX).max()))
            u = hpipm.U + riccati.dU  # an input the solution holds on its bound
            active += int(np.any(np.isclose(u, nlp.ocp.u_min, atol=1e-8) | np.isclose(u, nlp.ocp.u_max, atol=1e-8)))
        return step(correction)

    hpipm.step = compare_then_step
    plant_cfg = load_config("dms", "setpoint", "fair", overrides=[f"solver.cache_dir='{tmp_path}'"])
    _recorded_sequence(nlp, ref, plant_cfg, 30)
    # Measured: 27 (hard) and 29 (soft) of 30 QPs compared; HPIPM failed 2 and 4 at this tolerance, the
    # Riccati QP one of them (hard: infeasible for both); 5e-11 / 1e-10 from qpOASES, 1e-8 / 3e-9 from HPIPM.
    assert len(diffs) >= 25
    # the same solution as qpOASES to 1e-9, and as HPIPM to its tolerance's effect (1e-10: ~1e-8)
    assert len(exact) >= 4 and max(exact) <= 1e-9, exact
    assert max(diffs) <= 1e-7, max(diffs)
    assert active >= 5  # QPs whose solution holds bounds: the active-set method was exercised


def test_the_riccati_qp_reports_an_infeasible_qp_and_refuses_what_it_cannot_solve(seed_dynamics, cache):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    x0 = hover_state((0, 0, 0.5))
    x0[9] = -3.5  # far outside the +-3 m/s velocity box: no input brings x_1 inside
    opts = SqpOptions(compile=cache, qp_method="riccati", cold_start="sqp", max_iter=5)
    sol = RtiSolver(nlp, opts).solve(nlp.parameters(x0, x0), nlp.initial_guess(x0))
    assert not sol.success and sol.status == "QP_Infeasible", sol.status
    cond = DirectCollocation(N=10, h=0.05, condensed=True).transcribe(seed_ocp(seed_dynamics))
    with pytest.raises(ConfigError, match="qp_method = 'riccati' solves QPs with bounds on the inputs"):
        HpipmOcpQp(cond, SqpOptions(compile=cache, qp_method="riccati"))
    with pytest.raises(ConfigError, match="qp_method = 'riccati' takes the Gauss-Newton Hessian"):
        SqpOptions(qp_method="riccati", hessian="exact")
    with pytest.raises(ConfigError, match="qp_method = 'daqp' is the MCU's"):
        SqpOptions(qp_method="daqp")


def test_the_rti_on_the_riccati_qp_flies_the_set_point_as_on_hpipm(tmp_path):
    base = ["task.hold_time=1.0", f"solver.cache_dir='{tmp_path}'", "solver.backend='rti'"]
    ref = simulate(load_config("dms", "setpoint", "fair", overrides=base)).summary()
    res = simulate(load_config("dms", "setpoint", "fair", overrides=[*base, "solver.qp_method='riccati'"]))
    run = res.summary()
    assert run["failures"] == 0 and run["held"]
    assert run["steps_to_converge"] == ref["steps_to_converge"] == 23
    # hard bounds and the RTI correction, as with HPIPM: the plant stays inside the box
    assert res.loop.bound_excursion(res.x_min, res.x_max) <= 1e-6
