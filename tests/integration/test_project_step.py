"""The RTI correction's Gauss-Newton step in C (``solvers/c/cmpc_project.h``, the host's glue and the
MCU's) against its definition solved in numpy: the regularised least-norm step with frozen inputs."""

from __future__ import annotations

import ctypes
import subprocess
from importlib import resources

import numpy as np
import pytest

NX, NU = 13, 4
EPS = 1e-10


@pytest.fixture(scope="module")
def project_step(tmp_path_factory):
    """``cmpc_project_step`` compiled for NX = 13, NU = 4 in double, through ctypes."""
    folder = tmp_path_factory.mktemp("project")
    header = resources.files("crazympc") / "solvers" / "c" / "cmpc_project.h"
    (folder / "cmpc_project.h").write_text(header.read_text())
    (folder / "t.c").write_text(
        f'#define CMPC_NX {NX}\n#define CMPC_NU {NU}\n#include "cmpc_project.h"\n'
        "int t_project(const double *B, const double *r, const double *rows, const double *frozen, double *du)"
        " { return cmpc_project_step(B, r, rows, frozen, du); }\n"
    )
    so = folder / "libt.so"
    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", str(folder / "t.c"), "-o", str(so), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    dp = ctypes.POINTER(ctypes.c_double)

    def call(B, r, rows, frozen):
        du = np.zeros(NU)
        args = [np.asfortranarray(B), r, rows, frozen, du]
        status = lib.t_project(*(a.ctypes.data_as(dp) for a in args))
        return status, du

    return call


def _formula(B, r, rows, frozen):
    """``du = Bf' M y``, ``(M Bf Bf' M + diag(1 - rows) + eps I) y = M r``, ``M = diag(rows)``,
    ``Bf = B diag(1 - frozen)``: the step as the correction was first written (NX x NX; with more rows
    than free inputs nearly singular: solved densely it then loses digits, compared only where it
    does not)."""
    M, Bf = np.diag(rows), B @ np.diag(1 - frozen)
    K = M @ Bf @ Bf.T @ M + np.diag(1 - rows) + EPS * np.eye(NX)
    return Bf.T @ M @ np.linalg.solve(K, M @ r)


def _tikhonov(B, r, rows, frozen):
    """The same step as a least-squares problem, solved by SVD: the free inputs minimise
    ``|B[S] du - r[S]|^2 + eps |du|^2`` (the stacked system ``[B[S]; sqrt(eps) I] du = [r[S]; 0]``)."""
    free, sel = frozen == 0, rows == 1
    du = np.zeros(NU)
    A = np.vstack([B[sel][:, free], np.sqrt(EPS) * np.eye(int(free.sum()))])
    du[free] = np.linalg.lstsq(A, np.r_[r[sel], np.zeros(int(free.sum()))], rcond=None)[0]
    return du


@pytest.mark.parametrize("n_rows", [0, 1, 3, 4, 6, 13])
def test_the_c_step_is_the_regularised_least_norm_step(project_step, n_rows):
    rng = np.random.default_rng(n_rows)
    for trial in range(20):
        B = rng.normal(size=(NX, NU)) * 10.0 ** rng.uniform(-3, 0)
        r = rng.normal(size=NX) * 0.01
        rows = np.zeros(NX)
        rows[rng.choice(NX, n_rows, replace=False)] = 1.0
        frozen = (rng.uniform(size=NU) < 0.25).astype(float)
        status, du = project_step(B, r, rows, frozen)
        assert status == 0, trial
        want = _tikhonov(B, r, rows, frozen)
        np.testing.assert_allclose(du, want, rtol=1e-9, atol=1e-14)
        assert np.all(du[frozen == 1] == 0.0)  # frozen inputs held exactly
        sel = rows == 1
        if 0 < n_rows <= NU - int(frozen.sum()):  # no more rows than free inputs: met, but for eps
            gram = B[sel][:, frozen == 0] @ B[sel][:, frozen == 0].T
            bound = EPS / np.linalg.eigvalsh(gram).min() * np.abs(r[sel]).max() * n_rows * 2
            assert np.abs((B @ du)[sel] - r[sel]).max() <= bound
            np.testing.assert_allclose(du, _formula(B, r, rows, frozen), rtol=1e-6, atol=1e-12)


def test_a_non_finite_jacobian_is_refused_not_returned(project_step):
    B = np.ones((NX, NU))
    B[2, 1] = np.nan
    rows = np.zeros(NX)
    rows[[2, 5]] = 1.0
    status, _ = project_step(B, np.ones(NX), rows, np.zeros(NU))
    assert status == 1
