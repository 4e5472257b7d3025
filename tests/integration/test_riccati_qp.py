"""The project's Riccati QP (``solver.qp_method = 'riccati'``, ``c/cmpc_qp_riccati.c``) against HPIPM.

Both solve the same stage-wise QP exactly (HPIPM to a tight tolerance), so their steps must agree; the
Riccati QP's failures must be reported as the glue's statuses, and a closed loop flown with it must
reach the set-point as HPIPM's does.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.controller import NmpcController
from crazympc.dynamics import hover_state
from crazympc.errors import ConfigError
from crazympc.ocp import SoftConstraints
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
    numpy from the stage functions: its active set found by qpOASES (a dense active-set method) on the
    QP with the states eliminated, in the inputs and, with soft bounds, one slack per bounded state
    and stage (the NLP's); then that active set's KKT system solved in all the variables (the states,
    the inputs, the slacks; no condensing's rounding) by numpy's LU: dX, dU."""
    ocp, N, nx, nu = nlp.ocp, nlp.N, nlp.ocp.nx, nlp.ocp.nu
    stage, term = stage_functions(nlp)[:2]
    idx, soft = ocp.bounded_states, ocp.soft
    nb, nX, nU = len(idx), (N + 1) * nx, N * nu
    nS = N * nb if soft is not None else 0
    n, nz = nU + nS, nX + nU + nS  # condensed [dU, s]; whole z = [dX, dU, s]
    Hz, gz = np.zeros((nz, nz)), np.zeros(nz)
    E, e = [np.eye(nx, nz)], [qp.x0 - qp.X[0]]  # equalities of z: dx_0, then the dynamics
    T, t = np.zeros((nX, nU)), np.zeros(nX)  # dX = T dU + t
    t[:nx] = e[0]
    for k in range(N):
        A, B, b, Hk, gk = (np.asarray(v) for v in stage(qp.X[k], qp.U[k], qp.X[k + 1], qp.P[k], np.zeros(nx))[:5])
        xs, xn = slice(k * nx, (k + 1) * nx), slice((k + 1) * nx, (k + 2) * nx)
        us = slice(nX + k * nu, nX + (k + 1) * nu)
        T[xn], t[xn] = A @ T[xs], A @ t[xs] + b[:, 0]
        T[xn, k * nu : (k + 1) * nu] += B
        cols = np.r_[np.arange(xs.start, xs.stop), np.arange(us.start, us.stop)]
        Hz[np.ix_(cols, cols)] += Hk
        gz[cols] += gk[:, 0]
        row = np.zeros((nx, nz))
        row[:, xn], row[:, xs], row[:, us] = np.eye(nx), -A, -B
        E.append(row), e.append(b[:, 0])
    HN, gN = (np.asarray(v) for v in term(qp.X[N], qp.PN))
    Hz[N * nx : nX, N * nx : nX] += HN
    gz[N * nx : nX] += gN[:, 0]
    lbz, ubz = np.full(nz, -np.inf), np.full(nz, np.inf)
    lbz[nX : nX + nU], ubz[nX : nX + nU] = np.tile(ocp.u_min, N) - qp.U.ravel(), np.tile(ocp.u_max, N) - qp.U.ravel()
    rows, lo_r, up_r = [], [], []  # the state rows as rows of z, with their bounds
    for k in range(1, N + 1):
        for j, i in enumerate(idx):
            lo, up = ocp.x_min[i] - qp.X[k, i], ocp.x_max[i] - qp.X[k, i]
            r = np.zeros(nz)
            r[k * nx + i] = 1.0
            if soft is None:
                rows.append(r), lo_r.append(lo), up_r.append(up)
                continue
            s = nX + nU + (k - 1) * nb + j
            Hz[s, s], gz[s], lbz[s] = 2 * soft.l2, soft.l1, 0.0
            r_lo, r_up = r.copy(), r.copy()
            r_lo[s], r_up[s] = 1.0, -1.0  # x + s >= lo, x - s <= up
            rows += [r_lo, r_up]
            lo_r += [lo, -np.inf]
            up_r += [np.inf, up]
    R = np.array(rows)
    # condensed: z = M v + m, v = [dU, s]
    M = np.zeros((nz, n))
    M[:nX, :nU], M[nX:, :] = T, np.eye(n)
    m = np.r_[t, np.zeros(n)]
    Hv, gv, Av = M.T @ Hz @ M, M.T @ (Hz @ m + gz), R @ M
    shift = R @ m
    solver = ca.conic("exact", "qpoases", {"h": ca.DM(Hv).sparsity(), "a": ca.DM(Av).sparsity()},
                      {"printLevel": "none", "error_on_fail": True, "nWSR": 100000})  # fmt: skip
    sol = solver(h=Hv, g=gv, a=Av, lba=np.array(lo_r) - shift, uba=np.array(up_r) - shift,
                 lbx=lbz[nX:], ubx=ubz[nX:])  # fmt: skip
    lam_x, lam_a = np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_a"]).ravel()
    for j in np.flatnonzero(lam_x):  # an input or a slack on its bound (lam < 0: the lower one)
        E.append(np.eye(1, nz, nX + j)), e.append([lbz[nX + j] if lam_x[j] < 0 else ubz[nX + j]])
    for r, lam, lo, up in zip(R, lam_a, lo_r, up_r, strict=True):  # a state row on its bound
        if lam:
            E.append(r[None]), e.append([lo if lam < 0 else up])
    Ez, ez = np.vstack(E), np.concatenate(e)
    kkt = np.block([[Hz, Ez.T], [Ez, np.zeros((len(ez), len(ez)))]])
    z = np.linalg.solve(kkt, np.r_[-gz, ez])[:nz]
    return z[:nX].reshape(N + 1, nx), z[nX : nX + nU].reshape(N, nu)


@pytest.mark.parametrize("soft", [None, SoftConstraints(l1=1.0)], ids=["hard", "soft-violated"])
def test_the_riccati_qp_solves_every_qp_of_a_closed_loop_as_hpipm_does(seed_dynamics, cache, soft, tmp_path):
    """Every QP of a 30-step closed loop (a set-point, a second one, then references that change every
    step): the RTI, flown with the Riccati QP, hands each prepared QP to HPIPM as well. The soft bounds
    cost L1 = 1 per unit of violation: cheap enough that the QPs' solutions leave the box (the slack
    mode of the Riccati QP's rows)."""
    ocp = dataclasses.replace(seed_ocp(seed_dynamics), soft=soft)
    nlp = MultipleShooting(N=20, h=0.05).transcribe(ocp)
    flown = NmpcController(nlp, RtiSolver(nlp, SqpOptions(compile=cache, rti_core=False, qp_method="riccati")))
    riccati = flown.solver.qp
    hpipm = HpipmOcpQp(nlp, SqpOptions(compile=cache, **TIGHT))
    diffs, exact, active, outside = [], [], 0, 0
    step = riccati.step

    def compare_then_step(correction: float = 0.0) -> int:
        nonlocal active, outside
        for name in ("X", "U", "P", "PN", "x0"):
            getattr(hpipm, name)[:] = getattr(riccati, name)
        solved = riccati.feedback() == 0
        if hpipm.prepare() and hpipm.feedback() == 0:  # else HPIPM's iteration limit or minimum step
            assert solved, f"QP {len(diffs)}: HPIPM solved it, the Riccati QP's status {riccati.stats[0]}"
            diffs.append(max(np.abs(riccati.dU - hpipm.dU).max(), np.abs(riccati.dX - hpipm.dX).max()))
            if len(diffs) % 3 == 1:  # every third QP also against the dense active-set solution
                dX, dU = _dense_solution(nlp, hpipm)
                exact.append(max(np.abs(riccati.dU - dU).max(), np.abs(riccati.dX - dX).max()))
            u, x = riccati.U + riccati.dU, riccati.X + riccati.dX  # an input held on its bound, a state outside
            active += int(np.any(np.isclose(u, nlp.ocp.u_min, atol=1e-8) | np.isclose(u, nlp.ocp.u_max, atol=1e-8)))
            outside += int(np.any((x[1:] < nlp.ocp.x_min - 1e-6) | (x[1:] > nlp.ocp.x_max + 1e-6)))
        return step(correction)

    riccati.step = compare_then_step
    plant_cfg = load_config("dms", "setpoint", "fair", overrides=[f"solver.cache_dir='{tmp_path}'"])
    _recorded_sequence(nlp, flown, plant_cfg, 30)
    # Measured: 27 (hard) and 29 (soft) of the 30 QPs compared (HPIPM stopped without a solution at
    # the others, at this tolerance); from the dense reference 6e-11 / 6e-13, from HPIPM 1e-8 / 4e-8.
    assert len(diffs) >= 25
    # the dense reference's solution to 1e-9, and HPIPM's to its tolerance's effect (1e-10: ~1e-8)
    assert len(exact) >= 8 and max(exact) <= 1e-9, exact
    assert max(diffs) <= 1e-7, max(diffs)
    assert active >= 5  # QPs whose solution holds bounds: the active-set method was exercised
    assert (outside >= 5) if soft else outside == 0  # soft: QPs whose solution violates a state bound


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
