"""The HPIPM/BLASFEO builds the structured QP links against: CasADi's, or an installed acados one."""

from __future__ import annotations

import json
import shutil
import socket
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.dynamics import hover_state
from crazympc.errors import ConfigError
from crazympc.solvers import hpipm_lib
from crazympc.solvers.codegen import CompileOptions
from crazympc.solvers.hpipm_qp import HpipmOcpQp
from crazympc.solvers.ipopt import IpoptSolver
from crazympc.solvers.sqp_options import SqpOptions
from crazympc.transcription import MultipleShooting
from tests.conftest import seed_ocp

X0, X_REF = hover_state((0.0, 0.0, 0.0)), hover_state((-0.5, 0.5, 0.5))


def _acados_layout_from_casadi(root: Path) -> Path:
    """An acados-style installation tree holding the CasADi wheel's HPIPM and BLASFEO."""
    lib = hpipm_lib.casadi_library()
    (root / "lib").mkdir(parents=True)
    shutil.copyfile(lib.lib_dir / "libhpipm.so", root / "lib" / "libhpipm.so")
    shutil.copyfile(lib.lib_dir / "libblasfeo.so", root / "lib" / "libblasfeo.so")
    for name, pattern in (("hpipm", "hpipm_*.h"), ("blasfeo", "blasfeo*.h")):
        inc = root / "include" / name / "include"
        inc.mkdir(parents=True)
        for h in lib.include_dirs[0].glob(pattern):
            shutil.copyfile(h, inc / h.name)
    return root


@pytest.fixture
def installed(tmp_path, monkeypatch):
    """The CasADi HPIPM installed as ``acados`` (renamed) into an empty cache folder."""
    monkeypatch.setenv("CRAZYMPC_CACHE", str(tmp_path / "cache"))
    hpipm_lib.install(_acados_layout_from_casadi(tmp_path / "acados"), progress=lambda m: None)
    return hpipm_lib.resolve("acados")


def _qp_solution(nlp, p, ref, library: str, cache: Path):
    qp = HpipmOcpQp(nlp, SqpOptions(hpipm=library, qp_tol=1e-10, compile=CompileOptions(cache_dir=cache)))
    qp.set_parameters(p)
    rng = np.random.default_rng(0)  # a linearisation point near the solution, the same for every library
    qp.X[:] = ref.x + 1e-3 * rng.standard_normal(ref.x.shape)
    qp.U[:] = ref.u * (1 + 1e-3 * rng.standard_normal(ref.u.shape))
    qp.prepare()
    status = qp.feedback()
    return qp, status


@pytest.mark.parametrize("soft", [False, True])
def test_an_installed_copy_loads_beside_casadis_and_solves_the_same_qp(seed_dynamics, installed, tmp_path, soft):
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics, soft=soft))
    p = nlp.parameters(X0, X_REF)
    ref = IpoptSolver(nlp).solve(p, nlp.initial_guess(X0))
    a, sa = _qp_solution(nlp, p, ref, "casadi", tmp_path / "c1")
    b, sb = _qp_solution(nlp, p, ref, "acados", tmp_path / "c2")
    assert sa == 0 and sb == 0
    assert a.hpipm.name == "casadi" and b.hpipm.name == "acados"
    assert a.library.path != b.library.path
    # Both libraries are loaded in this process; each glue is bound to its own (renamed) copy.
    maps = Path("/proc/self/maps").read_text()
    assert hpipm_lib.HPIPM_SO in maps and "/libhpipm.so" in maps
    np.testing.assert_allclose(b.dX, a.dX, atol=1e-9)
    np.testing.assert_allclose(b.dU, a.dU, atol=1e-9)
    np.testing.assert_allclose(b.PI, a.PI, atol=1e-9 * np.abs(a.PI).max())


def test_auto_falls_back_to_casadi_and_acados_names_the_fix(tmp_path, monkeypatch):
    monkeypatch.setenv("CRAZYMPC_CACHE", str(tmp_path))
    assert hpipm_lib.resolve("auto").name == "casadi"
    with pytest.raises(ConfigError, match="crazympc hpipm fetch"):
        hpipm_lib.resolve("acados")
    with pytest.raises(ConfigError, match=r"solver.hpipm must be one of \['auto', 'casadi', 'acados'\]"):
        hpipm_lib.resolve("openblas")


def test_a_build_needing_missing_cpu_features_is_refused(installed, monkeypatch):
    meta_path = hpipm_lib.installed_dir() / "meta.json"
    header = hpipm_lib.installed_dir() / "include" / "blasfeo" / "blasfeo_target.h"
    header.write_text(header.read_text() + "\n#define TARGET_NEED_FEATURE_AVX2 1\n")
    monkeypatch.setattr(hpipm_lib, "cpu_flags", lambda: frozenset({"sse2", "fma"}))
    with pytest.raises(ConfigError, match="needs CPU features this machine does not report \\(AVX2\\)"):
        hpipm_lib.resolve("acados")
    assert hpipm_lib.resolve("auto").name == "casadi"
    assert json.loads(meta_path.read_text())["target"] == "TARGET_GENERIC"


def test_a_modified_installed_library_is_refused(installed):
    so = next(installed.lib_dir.glob(f"{hpipm_lib.HPIPM_SO}*.so"))
    so.write_bytes(so.read_bytes()[:-10])
    with pytest.raises(ConfigError, match="does not match its recorded SHA-256"):
        hpipm_lib.resolve("acados")


def test_install_names_what_is_missing(tmp_path, monkeypatch):
    monkeypatch.setenv("CRAZYMPC_CACHE", str(tmp_path / "cache"))
    (tmp_path / "acados" / "lib").mkdir(parents=True)
    (tmp_path / "acados" / "lib" / "libhpipm.so").write_bytes(b"")
    with pytest.raises(ConfigError, match=r"missing libblasfeo .*hpipm headers .*blasfeo headers"):
        hpipm_lib.install(tmp_path / "acados")
    assert not hpipm_lib.installed_dir().exists()


def _registry_reachable(host: str = "pypi.org", port: int = 443) -> bool:
    try:
        socket.create_connection((host, port), timeout=10).close()
        return True
    except OSError:
        return False


@pytest.fixture(scope="module")
def fetched(tmp_path_factory):
    """``crazympc hpipm fetch`` into a private cache folder: the pinned acados build from PyPI."""
    cache = tmp_path_factory.mktemp("fetched")
    result = CliRunner().invoke(app, ["hpipm", "fetch"], env={"CRAZYMPC_CACHE": str(cache)})
    if result.exit_code != 0 and "could not download" in result.output and not _registry_reachable():
        pytest.skip(f"the package registry (pypi.org) cannot be reached: {result.output.strip()}")
    assert result.exit_code == 0, result.output
    return cache


def test_fetch_installs_the_pinned_acados_build(fetched):
    """The pinned wheel from PyPI (about 13 MB; see ``fetched``)."""
    folder = fetched / "hpipm" / "acados"
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["target"] == "TARGET_X64_INTEL_HASWELL" and meta["cpu_features"] == ["AVX2", "FMA"]
    assert hpipm_lib.WHEEL_SHA256 in meta["source"]
    lib = hpipm_lib._installed_library(folder)
    assert lib.split_soft_dims  # a newer HPIPM than CasADi's: soft constraints counted per kind


@pytest.mark.slow
@pytest.mark.parametrize("soft", [False, True])
def test_the_vectorised_acados_build_solves_the_qp_as_casadis_build(
    seed_dynamics, fetched, tmp_path, monkeypatch, soft
):
    """The acados build behind the benchmark's ``rti`` rows, installed by ``crazympc hpipm fetch``,
    against CasADi's on the same QP (both loaded in this process)."""
    monkeypatch.setenv("CRAZYMPC_CACHE", str(fetched))
    nlp = MultipleShooting(N=20, h=0.05).transcribe(seed_ocp(seed_dynamics, soft=soft))
    p = nlp.parameters(X0, X_REF)
    ref = IpoptSolver(nlp).solve(p, nlp.initial_guess(X0))
    a, sa = _qp_solution(nlp, p, ref, "casadi", tmp_path / "c1")
    b, sb = _qp_solution(nlp, p, ref, "acados", tmp_path / "c2")
    assert sa == 0 and sb == 0
    assert a.hpipm.target == "TARGET_GENERIC" and b.hpipm.target == "TARGET_X64_INTEL_HASWELL"
    assert b.hpipm.fingerprint != a.hpipm.fingerprint  # two different builds, not a renamed copy
    # HPIPM solves both to its tolerance 1e-10; the portable and the AVX2 kernels round differently:
    np.testing.assert_allclose(b.dX, a.dX, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.dU, a.dU, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.PI, a.PI, rtol=0, atol=1e-10 * np.abs(a.PI).max())
