"""Where the compiled QP's multipliers sit in the NLP, and the real-time iteration's shift as C data.

The Python path of the ``rti`` backend builds the solution's ``lam_g`` from the QP's multipliers
(:func:`path_rows`), shifts the solution by one stage with the NLP's layouts
(:meth:`~crazympc.transcription.base.VectorLayout.shift`) and loads it back as the next linearisation
point. The C core (``c/ocp_rti.c``) does the same in place; :func:`rti_defines` gives it what that
takes as constant data: where x0 and the references sit in the parameter vector, and the shift of the
path-constraint multipliers as a gather derived from the layouts themselves (so that the two paths
agree, also where a block's successor has another shape and keeps its own value). The states, inputs
and gap multipliers shift stage by stage in C; :func:`check_stagewise_shift` makes sure the layouts
shift them that way.
"""

from __future__ import annotations

import numpy as np

from crazympc.errors import SolverError
from crazympc.transcription.base import Nlp


def path_rows(nlp: Nlp, nc: int) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Where the path constraints' multipliers ``nu`` (:attr:`HpipmOcpQp.NU_C`, flat) sit in the
    NLP's ``lam_g``: groups ``(rows of lam_g, positions in nu, side)``. Hard bounds: the ``path``
    rows, side 0 (``nu = lam_g``). Soft bounds (condensed collocation's ``soft_upper`` /
    ``soft_lower`` rows of its collocation points, which the transcription lists first at each
    stage, point by point): side +1 / -1, ``nu = lam_g[upper] + lam_g[lower]`` (the lower rows'
    multipliers are <= 0), and a solution's ``nu`` goes back to the side its sign belongs to."""
    if nc == 0:
        return []
    lay = nlp.g_layout
    if "path" in lay.names():
        return [(lay.index("path").ravel(), np.arange(nlp.N * nc), 0)]
    ocp = nlp.ocp
    idx = ocp.bounded_states
    nbx, groups = len(idx), []
    for name, side, bound in (("soft_upper", 1, ocp.x_max), ("soft_lower", -1, ocp.x_min)):
        if name not in lay.names():  # no finite bound on this side
            continue
        sel = np.flatnonzero(np.isfinite(bound[idx]))
        rows, pos = [], []
        for blk in lay.of(name):
            if blk.stage >= nlp.N:
                continue
            for j in range(nc // nbx):  # the collocation points, first in each stage's block
                rows.append(blk.start + j * len(sel) + np.arange(len(sel)))
                pos.append(blk.stage * nc + j * nbx + sel)
        groups.append((np.concatenate(rows), np.concatenate(pos), side))
    return groups


#: The C core's code of a path multiplier's term: the value (side 0), its positive part (an upper
#: row, side +1), its negative part (a lower row, side -1); 0 is no term.
_SIDE_FN = {0: 1, 1: 2, -1: 3}


def lamc_shift(nlp: Nlp, nc: int) -> tuple[np.ndarray, np.ndarray]:
    """The shift of the path multipliers as a gather, ``(src, fn)``, each ``(2, N nc)``: after the
    shift, ``nu'[i] = sum_t term(fn[t, i], nu[src[t, i]])`` (terms in this order; ``fn`` as
    :data:`_SIDE_FN`, 0: none). It is the composition the Python path applies: the solution writes
    ``nu`` into ``lam_g`` side by side (:func:`path_rows`), the layout shifts ``lam_g``, and the
    warm start sums the rows back into ``nu``.

    Raises:
        SolverError: a position of ``nu`` that three rows or more load (no such layout exists).
    """
    n = nlp.N * nc
    src, fn = np.zeros((2, n), dtype=int), np.zeros((2, n), dtype=int)
    groups = path_rows(nlp, nc)
    if not groups:
        return src, fn
    lay = nlp.g_layout
    perm = lay.shift(np.arange(lay.size)).astype(int)  # row r takes the value of row perm[r]
    written_from, written_side = np.full(lay.size, -1), np.zeros(lay.size, dtype=int)
    for rows, pos, side in groups:
        written_from[rows], written_side[rows] = pos, side
    count = np.zeros(n, dtype=int)
    for rows, pos, _ in groups:  # the load, group by group as SqpSolver._load sums them
        for row, q in zip(rows, pos, strict=True):
            s = perm[row]
            if written_from[s] < 0:  # a row the solution leaves at zero
                continue
            if count[q] == 2:
                raise SolverError(f"path multiplier {q} is loaded from more than two rows of lam_g")
            src[count[q], q], fn[count[q], q] = written_from[s], _SIDE_FN[int(written_side[s])]
            count[q] += 1
    return src, fn


def check_stagewise_shift(nlp: Nlp) -> None:
    """Check that the layouts shift x, u and the gap multipliers stage by stage, the last stage
    keeping its own (what ``c/ocp_rti.c`` does).

    Raises:
        SolverError: they do not.
    """
    for lay, name in ((nlp.w_layout, "x"), (nlp.w_layout, "u"), (nlp.g_layout, "gap")):
        idx = lay.index(name)
        perm = lay.shift(np.arange(lay.size)).astype(int)
        expected = np.vstack([idx[1:], idx[-1:]])
        if not np.array_equal(perm[idx], expected):
            raise SolverError(f"the {nlp.description}'s {name!r} blocks do not shift stage by stage")


def rti_defines(nlp: Nlp, nc: int) -> list[str]:
    """The C core's constant data (see ``c/ocp_rti.c``): where x0 and the references sit in the
    parameter vector, and the path multipliers' shift (:func:`lamc_shift`)."""
    lay = nlp.p_layout
    src, fn = lamc_shift(nlp, nc)
    src, fn = _padded(src), _padded(fn)
    return [
        f"static const int CMPC_PIDX_X0[] = {_ints(lay.index('x0'))};",
        f"static const int CMPC_PIDX_XREF[] = {_ints(lay.index('x_ref'))};",
        f"static const int CMPC_PIDX_UREF[] = {_ints(lay.index('u_ref'))};",
        f"static const int CMPC_LAMC_SRC[] = {_ints(src)};",
        f"static const unsigned char CMPC_LAMC_FN[] = {_ints(fn)};",
    ]


def _padded(a: np.ndarray) -> np.ndarray:
    """``(2, n)`` as two rows of ``n + 1`` (the C side's ``CMPC_NLAMC = N nc + 1`` per row)."""
    return np.hstack([a, np.zeros((2, 1), dtype=int)])


def _ints(values: np.ndarray) -> str:
    return "{" + ", ".join(str(int(v)) for v in np.asarray(values).ravel()) + "}"
