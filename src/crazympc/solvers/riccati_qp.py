"""The project's Riccati QP (``c/cmpc_qp.h``, ``c/cmpc_riccati.c``, ``c/cmpc_qp_riccati.c``) as C text:
for the host's compiled glue (``solver.qp_method = riccati``, :class:`~crazympc.solvers.hpipm_qp.HpipmOcpQp`)
and the MCU's build (:mod:`crazympc.mcu.generate`), and the products with A's structural nonzeros both
compile with it.
"""

from __future__ import annotations

import re
from importlib import resources

import casadi as ca

from crazympc.errors import ConfigError
from crazympc.transcription.base import Nlp

#: The QP's interface and solver, in the order they are concatenated into the host's glue.
QP_SOURCES = ("cmpc_qp.h", "cmpc_riccati.h", "cmpc_riccati.c", "cmpc_qp_riccati.c")

#: A bound side beyond this is no bound: the host's glue writes an infinite bound as 1e8
#: (``hpipm_qp._c_array``), the MCU's as 1e30.
HOST_ABSENT = 1e7


def a_pattern(nlp: Nlp) -> tuple[list[int], list[int]]:
    """The structural nonzeros of the stage Jacobian A = dF/dx as compressed columns (column pointers,
    row indices): the entries of A that can be nonzero for some (x, u)."""
    nx, nu = nlp.ocp.nx, nlp.ocp.nu
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    sp = ca.jacobian(nlp.shooting.F(x, u), x).sparsity()
    return [int(v) for v in sp.colind()], [int(v) for v in sp.row()]


def a_products(nlp: Nlp) -> list[str]:
    """``CMPC_A_NNZ`` and two straight-line C functions over A's structural nonzeros (:func:`a_pattern`;
    A dense and column-major, NX x NX): ``cmpc_a_mul(A, x, y)``, y += A x, and ``cmpc_at_mul(A, x, y)``,
    y += A' x; the Riccati QP skips A's structural zeros with them (the RK4 step's A: 100 of 169)."""
    colptr, rows = a_pattern(nlp)
    nx = nlp.ocp.nx
    nz = [(rows[n], j) for j in range(nx) for n in range(colptr[j], colptr[j + 1])]
    mul = [f"  y[{r}] += A[{r + j * nx}] * x[{j}];" for r, j in nz]
    tmul = [f"  y[{j}] += A[{r + j * nx}] * x[{r}];" for r, j in nz]
    head = "static inline void {0}(const cmpc_real *restrict A, const cmpc_real *restrict x, cmpc_real *restrict y) {{"
    return [
        f"#define CMPC_A_NNZ {len(nz)}",
        "/* y += A x and y += A' x over A's structural nonzeros (crazympc.solvers.riccati_qp.a_products). */",
        head.format("cmpc_a_mul"), *mul, "}",
        head.format("cmpc_at_mul"), *tmul, "}",
    ]  # fmt: skip


def check(nlp: Nlp) -> None:
    """Raise a :class:`ConfigError` unless the Riccati QP can solve this NLP's QPs on the host.

    Raises:
        ConfigError: path constraints (condensed collocation's collocation-point bounds).
    """
    if nlp.shooting is None or nlp.shooting.path is not None:
        raise ConfigError(
            f"solver.qp_method = 'riccati' solves QPs with bounds on the inputs and the node states; the "
            f"{nlp.description} has path constraints: use solver.qp_method = 'hpipm'"
        )


def host_source(nlp: Nlp, iter_max: int, tol: float) -> str:
    """The QP's C files for the host's glue (after its ``#define`` lines, before ``ocp_sqp.h``): double
    precision, the problem's A products, the local ``#include`` lines dropped (concatenated)."""
    folder = resources.files("crazympc") / "solvers" / "c"
    text = "\n".join(re.sub(r'^#include "[^"]+"$', "", (folder / n).read_text(), flags=re.M) for n in QP_SOURCES)
    shim = [
        "typedef double cmpc_real;",
        "#define CMPC_FLOAT32 0",
        "#define CMPC_RQP_NO_INTERFACE 1 /* the glue holds one solver state per handle */",
        "#define CMPC_QP_WMAX (CMPC_N * (CMPC_NU + CMPC_NBX)) /* every input and one side of every state row */",
        f"#define CMPC_QP_ITER_MAX {int(iter_max)}",
        f"#define CMPC_RQP_TOL {float(tol)!r}",
        f"#define CMPC_QP_ABSENT {HOST_ABSENT!r}",
        *a_products(nlp),
    ]
    return "\n".join(shim) + "\n" + text
