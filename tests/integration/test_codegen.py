"""The compile cache: reuse, corruption, concurrency, and the fallback without a compiler."""

from __future__ import annotations

import multiprocessing as mp
import warnings

import casadi as ca
import numpy as np
import pytest

from crazympc.solvers import codegen
from crazympc.solvers.codegen import CompileOptions, build


def _functions(scale: float = 2.0) -> list[ca.Function]:
    x = ca.SX.sym("x", 3)
    return [ca.Function("square_scaled", [x], [scale * x**2])]


def test_built_library_computes_what_casadi_computes(tmp_path):
    lib = build("t1", _functions(), CompileOptions(cache_dir=tmp_path))
    assert lib is not None and not lib.from_cache
    f = lib.function("square_scaled")
    np.testing.assert_allclose(np.asarray(f([1.0, -2.0, 3.0])).ravel(), [2.0, 8.0, 18.0])


def test_second_build_is_served_from_the_cache_without_compiling(tmp_path):
    opts = CompileOptions(cache_dir=tmp_path)
    first = build("t2", _functions(), opts)
    calls = codegen.COMPILER_CALLS["count"]
    second = build("t2", _functions(), opts)
    assert second.from_cache and second.path == first.path
    assert codegen.COMPILER_CALLS["count"] == calls
    other = build("t2", _functions(scale=3.0), opts)  # a different problem: a different entry
    assert not other.from_cache and other.path != first.path


def test_the_cache_key_covers_every_glue_source(tmp_path, seed_dynamics):
    # The glue is six C files appended to the generated code, and with solver.qp_method = 'riccati'
    # the Riccati QP's four before them: the key hashes the whole source, so a change in any one of
    # them is a new entry.
    import re
    from importlib import resources

    from crazympc.solvers.hpipm_qp import GLUE_SOURCES, HpipmOcpQp
    from crazympc.solvers.riccati_qp import QP_SOURCES
    from crazympc.solvers.sqp_options import SqpOptions
    from crazympc.transcription import MultipleShooting
    from tests.conftest import seed_ocp

    assert GLUE_SOURCES == ("cmpc_project.h", "ocp_sqp.h", "ocp_irk.c", "ocp_rqp.c", "ocp_sqp.c", "ocp_rti.c")
    assert QP_SOURCES == ("cmpc_qp.h", "cmpc_riccati.h", "cmpc_riccati.c", "cmpc_qp_riccati.c")
    nlp = MultipleShooting(N=5, h=0.05).transcribe(seed_ocp(seed_dynamics))
    glues = {
        method: HpipmOcpQp(nlp, SqpOptions(compile=CompileOptions(cache_dir=tmp_path), qp_method=method))._glue()
        for method in ("hpipm", "riccati")
    }
    folder = resources.files("crazympc") / "solvers" / "c"
    assert sorted(p.name for p in folder.iterdir() if p.suffix in (".c", ".h")) == sorted(GLUE_SOURCES + QP_SOURCES)
    for name in GLUE_SOURCES:
        assert all((folder / name).read_text() in glue for glue in glues.values()), name
    for name in QP_SOURCES:  # concatenated without their local #include lines
        text = re.sub(r'^#include "[^"]+"$', "", (folder / name).read_text(), flags=re.M)
        assert text in glues["riccati"] and text not in glues["hpipm"], name
    opts = CompileOptions(cache_dir=tmp_path)
    a, b = build("t7", _functions(), opts, extra_c="/* one */"), build("t7", _functions(), opts, extra_c="/* two */")
    assert a.key != b.key and not b.from_cache


def test_a_corrupted_entry_is_rebuilt_not_loaded(tmp_path):
    opts = CompileOptions(cache_dir=tmp_path)
    lib = build("t3", _functions(), opts)
    lib.path.write_bytes(lib.path.read_bytes()[:1000])  # truncated library
    with pytest.warns(UserWarning, match="corrupted; rebuilding"):
        again = build("t3", _functions(), opts)
    assert not again.from_cache
    np.testing.assert_allclose(np.asarray(again.function("square_scaled")([1, 1, 1])).ravel(), [2, 2, 2])


def test_no_compiler_warns_and_returns_none(tmp_path):
    opts = CompileOptions(cache_dir=tmp_path, compiler="no-such-cc")
    with pytest.warns(UserWarning, match="compiler 'no-such-cc' not found"):
        assert build("t4", _functions(), opts) is None


def test_a_failing_compile_warns_and_returns_none(tmp_path):
    opts = CompileOptions(cache_dir=tmp_path)
    with pytest.warns(UserWarning, match="compiling t5 failed"):
        assert build("t5", _functions(), opts, extra_c="this is not C;") is None
    assert not list(tmp_path.glob("t5-*"))  # nothing half-built left in the cache


def _build_in_child(cache_dir, queue):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lib = build("t6", _functions(), CompileOptions(cache_dir=cache_dir))
    queue.put(np.asarray(lib.function("square_scaled")([2, 2, 2])).ravel().tolist())


def test_two_concurrent_builds_of_the_same_problem_both_succeed(tmp_path):
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_build_in_child, args=(tmp_path, queue)) for _ in range(2)]
    for p in procs:
        p.start()
    results = [queue.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    assert results == [[8.0, 8.0, 8.0]] * 2
    assert len(list(tmp_path.glob("t6-*"))) == 1


def test_without_a_compiler_the_compiled_backends_fall_back_to_ipopt(tmp_path, seed_dynamics):
    from crazympc.controller import NmpcController
    from crazympc.dynamics import hover_state
    from crazympc.solvers import SqpOptions, make_solver
    from crazympc.solvers.ipopt import IpoptSolver
    from crazympc.transcription import MultipleShooting
    from tests.conftest import seed_ocp

    nlp = MultipleShooting(N=10, h=0.05).transcribe(seed_ocp(seed_dynamics))
    opts = SqpOptions(compile=CompileOptions(cache_dir=tmp_path, compiler="no-such-cc"))
    with pytest.warns(UserWarning, match="compiler 'no-such-cc' not found"):
        with pytest.warns(UserWarning, match=r"'rti' is not available: .*falling back to 'ipopt'"):
            solver = make_solver(nlp, "rti", sqp=opts)
    assert isinstance(solver, IpoptSolver)
    x0 = hover_state((0.0, 0.0, 0.5))
    step = NmpcController(nlp, solver).step(x0, hover_state((0.1, 0.0, 0.5)))
    assert step.success


def test_the_default_flags_are_crazympc_cflags_else_native_where_the_compiler_builds_for_this_cpu(
    tmp_path, monkeypatch
):
    monkeypatch.delenv("CRAZYMPC_CFLAGS", raising=False)
    monkeypatch.delenv("CC", raising=False)
    assert CompileOptions().flags == ("-O3", "-march=native")  # gcc on this x86-64 machine
    refusing = tmp_path / "cc-without-native"  # a compiler that cannot build for the host's CPU
    refusing.write_text('#!/bin/sh\nfor a in "$@"; do [ "$a" = -march=native ] && exit 1; done\nexec gcc "$@"\n')
    refusing.chmod(0o755)
    assert codegen.native_flags(str(refusing)) == ("-O3",)  # the portable fallback
    assert codegen.native_flags("no-such-cc") == ("-O3",)
    monkeypatch.setenv("CC", str(refusing))
    lib = build("t_portable", _functions(), CompileOptions(cache_dir=tmp_path))
    assert lib is not None and '"-O3"' in lib.path.parent.joinpath("meta.json").read_text()
    monkeypatch.setenv("CRAZYMPC_CFLAGS", " -O0  -g ")
    assert CompileOptions().flags == ("-O0", "-g")
    lib = build("t_flags", _functions(), CompileOptions(cache_dir=tmp_path))
    assert lib is not None and "-g" in lib.path.parent.joinpath("meta.json").read_text()  # the key covers them


def test_a_native_build_is_keyed_by_what_native_means_on_this_cpu(tmp_path, monkeypatch):
    native = ("-O3", "-march=native")
    target = codegen.target_fingerprint("gcc", native)
    assert "-march=" in target and "-march=native" not in target  # gcc's expansion for this CPU
    assert codegen.target_fingerprint("gcc", ("-O3",)) == ""
    opts = CompileOptions(cache_dir=tmp_path, flags=native)
    first = build("t_native", _functions(), opts)
    assert build("t_native", _functions(), opts).from_cache
    monkeypatch.setattr(codegen, "target_fingerprint", lambda cc, flags: "-march=another-cpu")
    other = build("t_native", _functions(), opts)  # the same cache seen from another machine
    assert not other.from_cache and other.key != first.key


@pytest.mark.parametrize("qp_method", ["hpipm", "riccati"])
def test_the_native_build_flies_the_same_steps_as_the_portable_one(seed_dynamics, tmp_path, qp_method):
    """-march=native lets gcc fuse multiplies and adds (the last bits change): the RTI's closed loop
    built at -O3 -march=native and at -O0, fed the same states, gives the same statuses and QP
    iterations and inputs within 1e-6 krpm."""
    from crazympc.config import load_config
    from crazympc.controller import NmpcController
    from crazympc.dynamics import hover_state
    from crazympc.runner import build_plant
    from crazympc.solvers import RtiSolver, SqpOptions
    from crazympc.transcription import MultipleShooting
    from tests.conftest import seed_ocp

    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics))
    ctrls = [
        NmpcController(nlp, RtiSolver(nlp, SqpOptions(qp_method=qp_method, compile=CompileOptions(flags=flags))))
        for flags in (("-O0",), ("-O3", "-march=native"))
    ]
    plant = build_plant(load_config("dms", "setpoint", "fair", overrides=[f"solver.cache_dir='{tmp_path}'"]))
    x, target, du = hover_state((0.0, 0.0, 0.0)), hover_state((-0.5, 0.5, 0.5)), []
    for k in range(25):
        a, b = (c.step(x, target) for c in ctrls)
        assert a.success and (a.solution.status, a.solves) == (b.solution.status, b.solves), k
        assert a.solution.qp_iterations == b.solution.qp_iterations, k
        du.append(np.abs(a.u - b.u).max())
        x = plant.simulate(x, a.u, nlp.h)
    assert max(du) < 1e-6
    assert np.linalg.norm(x[:3] - target[:3]) < 0.05  # it flew to the set-point


def test_generated_code_gives_the_same_numbers_at_o0_and_o2(tmp_path):
    """What lets the suite build at -O0 (crazympc.solvers.codegen.default_flags): the model's RK4 step,
    compiled at both levels, gives bit for bit the same next states on random states and inputs."""
    from crazympc.dynamics import Dynamics
    from crazympc.integrators import rk4
    from crazympc.params import load_params

    step = rk4(Dynamics(load_params("seed_corrected")).f, 0.05, name="o_step")
    rng = np.random.default_rng(0)
    xs, us = rng.normal(size=(20, 13)), rng.uniform(10.0, 22.0, size=(20, 4))
    outs = []
    for flags in (("-O0",), ("-O2",)):
        lib = build(f"o_step_{flags[0][1:]}", [step], CompileOptions(cache_dir=tmp_path, flags=flags))
        f = lib.function("o_step")
        outs.append(np.array([np.asarray(f(x, u)).ravel() for x, u in zip(xs, us, strict=True)]))
    assert np.isfinite(outs[0]).all()
    np.testing.assert_array_equal(outs[0], outs[1])
