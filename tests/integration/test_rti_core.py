"""The real-time iteration's C core (``c/ocp_rti.c``) against the Python-driven RTI step.

The reference is the ``rti`` backend with ``solver.rti_core = false``: the controller shifts the
solution and the solver prepares and feeds back, call by call. Both controllers are fed the same
recorded closed-loop sequence of states and references, and every step must agree: the input, where
it came from, the status, the iterations, the solution and its multipliers.
"""

from __future__ import annotations

import numpy as np
import pytest

from crazympc.config import load_config
from crazympc.controller import ControllerOptions, InputSource, NmpcController
from crazympc.dynamics import hover_state
from crazympc.runner import build_plant, simulate
from crazympc.solvers import CompileOptions, RtiSolver, SqpOptions
from crazympc.solvers.rti_shift import lamc_shift, path_rows
from crazympc.transcription import DirectCollocation, MultipleShooting
from tests.conftest import seed_ocp

X0 = hover_state((0.0, 0.0, 0.0))
TARGETS = (hover_state((-0.5, 0.5, 0.5)), hover_state((0.3, -0.2, 0.8)))


@pytest.fixture(scope="module")
def cache():
    """The default compile cache, shared with the other tests and workers: its keys cover the code."""
    return CompileOptions()


def _controllers(nlp, cache, retry_cold=True, **options):
    """The Python-driven reference and the C core, on the same problem and options."""
    ctrl = ControllerOptions(retry_cold=retry_cold)
    ref = NmpcController(nlp, RtiSolver(nlp, SqpOptions(compile=cache, rti_core=False, **options)), ctrl)
    core = NmpcController(nlp, RtiSolver(nlp, SqpOptions(compile=cache, **options)), ctrl)
    assert ref.solver.core is None and core.solver.core is not None
    return ref, core


def _recorded_sequence(nlp, ctrl, plant_cfg, steps):
    """States and references of a closed loop of ``ctrl`` against the plant: a set-point, a second
    one from step 12 (the references change: the QP is linearised again in the feedback), and from
    step 20 node-by-node references along a line (they change every step)."""
    plant = build_plant(plant_cfg)
    x, seq = X0.copy(), []
    for k in range(steps):
        if k < 20:
            x_ref = TARGETS[0] if k < 12 else TARGETS[1]
        else:
            nodes = np.arange(nlp.N + 1) + k
            x_ref = np.stack([hover_state((0.3 - 0.002 * i, -0.2, 0.8)) for i in nodes])
        seq.append((x.copy(), x_ref))
        x = plant.simulate(x, ctrl.step(x, x_ref).u, nlp.h)
    return seq


def _assert_same_step(a, b, k):
    sa, sb = a.solution, b.solution
    assert (a.source, sa.status, sa.success, a.solves) == (b.source, sb.status, sb.success, b.solves), k
    assert (sa.iterations, sa.qp_iterations) == (sb.iterations, sb.qp_iterations), k
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9, err_msg=f"step {k}")
    np.testing.assert_allclose(sb.w, sa.w, rtol=0, atol=1e-9, err_msg=f"step {k}")
    np.testing.assert_allclose(sb.lam_g, sa.lam_g, rtol=0, atol=1e-9 * max(1.0, np.abs(sa.lam_g).max()))
    np.testing.assert_allclose([sb.max_violation, sb.defect], [sa.max_violation, sa.defect], rtol=0, atol=1e-12)


CASES = [
    ("dms", False, "gauss-newton"),
    ("dms", True, "gauss-newton"),
    ("dcc", False, "gauss-newton"),
    ("dcc", True, "gauss-newton"),
    ("dms", False, "exact"),
    ("dcc", True, "exact"),  # the path multipliers' shift (soft: split by sign, summed back)
]


@pytest.mark.parametrize("method, soft, hessian", CASES)
def test_the_c_core_step_equals_the_python_rti_step_on_a_recorded_sequence(
    seed_dynamics, cache, method, soft, hessian, tmp_path
):
    tr = MultipleShooting(N=20, h=0.05) if method == "dms" else DirectCollocation(N=20, h=0.05, condensed=True)
    nlp = tr.transcribe(seed_ocp(seed_dynamics, soft=soft))
    ref, core = _controllers(nlp, cache, hessian=hessian)
    plant_cfg = load_config("dms", "setpoint", "fair", overrides=[f"solver.cache_dir='{tmp_path}'"])
    seq = _recorded_sequence(nlp, ref, plant_cfg, 30)
    ref.reset()
    recorded = ref.solver.corrections  # the recording's own corrections
    relinearised = cold_retries = 0
    for k, (x, x_ref) in enumerate(seq):
        a, b = ref.step(x, x_ref), core.step(x, x_ref)
        _assert_same_step(a, b, k)
        assert a.success, (k, a.solution.status)
        relinearised += int(core.solver.core.stats[17])
        if k > 0 and b.solves == 1:  # after the cold start: one C call, one QP; the preparation inside it
            assert b.solution.iterations == 1 and b.t_prepare > 0
        elif k > 0:  # the step that fails at the jump of the set-point: IPOPT's cold solve, on both paths
            cold_retries += 1
            assert b.solves == 2 and b.solution.status.endswith("(IPOPT cold start)")
    assert relinearised == 1 + (len(seq) - 20)  # the new set-point, then every step of the line
    assert ref.solver.corrections - recorded == core.solver.corrections  # the bound correction: the same steps
    assert cold_retries <= 2
    if hessian == "exact" and nlp.shooting.path is not None:
        assert np.abs(core.solver.core.LAM_C).max() > 1.0  # the path multipliers carried are real ones


def test_the_path_multipliers_shift_as_the_layout_shifts_them(seed_dynamics):
    # Soft condensed collocation: each stage's soft rows are the collocation points' bounds and the
    # node's; stage 0 has no node row and stage N only it, so those blocks keep their own values.
    nlp = DirectCollocation(N=4, h=0.05, condensed=True).transcribe(seed_ocp(seed_dynamics, soft=True))
    nc = nlp.shooting.path.size1_out(0)
    src, fn = lamc_shift(nlp, nc)
    rng = np.random.default_rng(3)
    nu = rng.normal(size=nlp.N * nc)
    lam_g = np.zeros(nlp.g_layout.size)  # what the solution writes: each sign on its side
    for rows, pos, side in path_rows(nlp, nc):
        lam_g[rows] = np.maximum(nu[pos], 0.0) if side > 0 else np.minimum(nu[pos], 0.0)
    shifted, expected = nlp.g_layout.shift(lam_g), np.zeros_like(nu)
    for rows, pos, _ in path_rows(nlp, nc):
        np.add.at(expected, pos, shifted[rows])
    terms = {0: lambda v: 0.0 * v, 1: lambda v: v, 2: lambda v: np.maximum(v, 0), 3: lambda v: np.minimum(v, 0)}
    got = sum(np.array([terms[f](nu[s]) for s, f in zip(src[t], fn[t], strict=True)]) for t in range(2))
    np.testing.assert_array_equal(got, expected)
    stage0 = slice(0, nc)
    np.testing.assert_array_equal(got[stage0], nu[stage0])  # stage 0 keeps its own: the quirk reproduced
    np.testing.assert_array_equal(got[nc : 2 * nc], nu[2 * nc : 3 * nc])  # stage 1 takes stage 2's


def _falling(x_ref):
    """Falling at 3.5 m/s with the 3 m/s hard bound 0.01 s ahead: the QP is infeasible."""
    x = x_ref.copy()
    x[9] = -3.5
    return x


@pytest.mark.parametrize("retry_cold", [False, True])
def test_a_failed_c_core_qp_is_never_applied(seed_dynamics, cache, retry_cold):
    nlp = MultipleShooting(N=10, h=0.01).transcribe(seed_ocp(seed_dynamics))
    ref, core = _controllers(nlp, cache, retry_cold=retry_cold, max_iter=5)
    x_ref = hover_state((0.0, 0.0, 0.5))
    sequence = [x_ref, x_ref, _falling(x_ref), _falling(x_ref), x_ref, x_ref]
    steps = [(ref.step(x, x_ref), core.step(x, x_ref)) for x in sequence]
    for k, (a, b) in enumerate(steps):
        _assert_same_step(a, b, k)
    plan = steps[1][1].solution.u
    failed = steps[2][1]
    assert not failed.success and failed.source is InputSource.PREVIOUS_PLAN
    assert failed.solution.status in {"QP_Min_Step", "QP_Max_Iterations"}, failed.solution.status
    assert failed.solves == (2 if retry_cold else 1)  # the C step, then (retry) IPOPT's cold solve
    np.testing.assert_array_equal(failed.u, plan[1])  # the last plan's next input, not the failed QP's
    again = steps[3][1]
    assert again.source is InputSource.PREVIOUS_PLAN and again.solves == 1  # the core was not prepared: cold
    np.testing.assert_array_equal(again.u, plan[2])
    recovered, warm = steps[4][1], steps[5][1]
    assert recovered.success and recovered.solution.status.endswith("(IPOPT cold start)")
    assert warm.success and warm.solution.iterations == 1 and core.solver.core.prepared


def test_the_python_path_is_selected_by_the_configuration(tmp_path):
    over = ["solver.backend=rti", f"solver.cache_dir='{tmp_path}'"]
    cfg = load_config("dms", "setpoint", "fair", overrides=[*over, "solver.rti_core=false"])
    assert cfg.solver.sqp().rti_core is False
    assert load_config("dms", "setpoint", "fair", overrides=over).solver.sqp().rti_core is True


@pytest.mark.slow
@pytest.mark.parametrize("method, soft", [("dms", False), ("dms", True), ("dc", False), ("dc", True)])
def test_the_c_core_reaches_the_setpoint_in_as_many_steps_as_ipopt(tmp_path, method, soft):
    base = ["task.hold_time=1.0", f"solver.cache_dir='{tmp_path}'", f"ocp.soft={str(soft).lower()}"]
    ref = simulate(load_config(method, "setpoint", "fair", overrides=base)).summary()
    over = [*base, "solver.backend=rti", "transcription.condensed=true"]
    run = simulate(load_config(method, "setpoint", "fair", overrides=over)).summary()
    assert run["failures"] == 0 and run["held"]
    assert run["steps_to_converge"] == ref["steps_to_converge"]


@pytest.mark.parametrize("h", [0.01, 0.05])
def test_the_rti_qp_tolerance_moves_the_input_by_little(seed_dynamics, cache, h, tmp_path):
    # rti_qp_tol (default 1e-5) against QPs solved to 1e-8 on the same recorded states: the same
    # statuses and iterations, inputs within 0.05 krpm (the MCU's agreement target, issue 14).
    nlp = MultipleShooting(N=20, h=h).transcribe(seed_ocp(seed_dynamics))
    assert SqpOptions().rti_qp_tol == 1e-5
    tight = NmpcController(nlp, RtiSolver(nlp, SqpOptions(compile=cache, rti_qp_tol=1e-8)))
    loose = NmpcController(nlp, RtiSolver(nlp, SqpOptions(compile=cache)))
    plant = build_plant(load_config("dms", "setpoint", "fair", overrides=[f"solver.cache_dir='{tmp_path}'"]))
    x, du, iterations = X0.copy(), [], [0, 0]
    for _ in range(round(1.0 / h)):
        a, b = tight.step(x, TARGETS[0]), loose.step(x, TARGETS[0])
        assert a.success and b.success and a.solves == b.solves == 1
        du.append(np.abs(a.u - b.u).max())
        iterations[0] += a.solution.qp_iterations
        iterations[1] += b.solution.qp_iterations
        x = plant.simulate(x, a.u, h)
    assert max(du) < 0.05 and max(du) > 0  # a real difference, and a small one
    assert iterations[1] < iterations[0]  # fewer interior-point iterations in all


def test_the_glue_allocates_only_when_it_is_created():
    # Every malloc / calloc of the glue sits in a function that creates or allocates (cmpc_create and
    # its parts, the implicit integrator's work); the real-time step's own file allocates nothing.
    import re
    from importlib import resources

    folder = resources.files("crazympc") / "solvers" / "c"
    owners = []
    for name in ("ocp_sqp.c", "ocp_irk.c", "ocp_rti.c"):
        function = None
        for line in (folder / name).read_text().splitlines():
            head = re.match(r"^(?:static )?\w[\w ]*?\*?\s*(cmpc_\w+)\(", line)  # a definition, not a call
            if head:
                function = head[1]
            if re.search(r"\b(malloc|calloc|realloc)\(", line):
                owners.append((name, function))
    assert owners and all(re.search(r"create|alloc", f) for _, f in owners), owners
    assert not [o for o in owners if o[0] == "ocp_rti.c"]
