"""FATROP agrees with IPOPT on the multiple-shooting OCP (solved in the lifted form)."""

from __future__ import annotations

import numpy as np
import pytest

from crazympc import runner
from crazympc.config import Method, load_config
from crazympc.solvers import FatropOptions, FatropSolver, IpoptOptions, IpoptSolver


def _nlp(preset: str):
    cfg = load_config(Method.DMS, "setpoint", preset)
    ocp = runner.build_ocp(cfg, runner.build_dynamics(cfg))
    nlp = runner.build_transcription(cfg).transcribe(ocp)
    x0, xr = runner.task_states(cfg)
    return nlp, nlp.parameters(x0, xr), nlp.initial_guess(x0)


# paper (h = 0.01): FATROP converges to tol 1e-8 and agrees with IPOPT to 1e-5. fair (h = 0.05):
# the lifted form still stalls below tol 1e-6 (inertia corrections at mu = 1e-7), so it is checked
# at tol 1e-5, where FATROP's primal is within 2e-4 of IPOPT's.
@pytest.mark.parametrize("preset, tol, atol", [("paper", 1e-8, 1e-5), ("fair", 1e-5, 5e-4)])
def test_fatrop_matches_ipopt_on_dms(preset, tol, atol):
    nlp, p, w0 = _nlp(preset)
    ref = IpoptSolver(nlp, IpoptOptions(tol=1e-10)).solve(p, w0)
    fat = FatropSolver(nlp, FatropOptions(tol=tol))
    sol = fat.solve(p, w0)
    assert fat.lifted
    assert ref.success and sol.success, sol.status
    assert sol.w.shape == ref.w.shape and sol.lam_g.shape == ref.lam_g.shape
    np.testing.assert_allclose(sol.w, ref.w, atol=atol, rtol=0)
    assert sol.cost == pytest.approx(ref.cost, rel=atol)
    assert sol.max_violation < 1e-6
    # multipliers mapped back to the caller's layout (gap multipliers included)
    assert np.abs(sol.lam_g - ref.lam_g).max() <= 10 * atol * np.abs(ref.lam_g).max()


def test_fatrop_unlifted_dms_is_the_reported_failure():
    """The plain multiple-shooting form is what FATROP does not converge on (kept as a fact)."""
    nlp, p, w0 = _nlp("fair")
    sol = FatropSolver(nlp, FatropOptions(tol=1e-4, max_iter=60, lift=False)).solve(p, w0)
    assert not sol.success and sol.iterations > 60  # it runs into the iteration limit: no other failure
