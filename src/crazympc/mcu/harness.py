"""The output of the C harness (``mcu/c/mcu_harness.c``), parsed: one line per step, numbers as the
hexadecimal bits of their IEEE value (exact)."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from crazympc.mcu.toolchain import ToolchainError

#: The phases the harness times inside a step (``cmpc_profile``, in clocks: instructions under QEMU).
PHASES = ("linearise", "condense", "factorise", "condense_x0", "solve")


@dataclass(frozen=True)
class Fault:
    """A step fed a bad state: its status, input source, input and the input that must come out."""

    status: int
    source: int
    u: np.ndarray
    u_expected: np.ndarray


@dataclass
class HarnessRun:
    """Everything one harness run printed.

    Attributes:
        clock_check: (clocks counted, instructions) of a loop of known length (0, 0 on the host).
        arena_used, arena_size: Bytes of the QP's static arena used at init, and its size.
        init_status: ``cmpc_mcu_init``'s return (0: the workspace fits).
        cold: The cold start (the RTI from hover at the first state): status, source, QP iterations,
            clocks, u (4,).
        k, status, source, qp_iterations: Per step (K,).
        feedback, prepare: Clocks of ``cmpc_mcu_feedback`` and ``cmpc_mcu_prepare`` per step (K,).
        phases: Clocks of :data:`PHASES` per step (K, 5).
        u: The inputs (K, 4), krpm (chained: the C step's own plan from step 1 on).
        planned_status, u_planned: Every step again from the recorded plan of that step (K,), (K, 4).
        faults: By name (``infeasible``: hard bounds only; ``nonfinite``).
        late_allocations: Arena allocations after init (none expected).
        stack_peak: Bytes of the stack region ever used (0 on the host: not measured).
        qp_resolves: QPs solved again in the whole run (DAQP: rows made soft after a solve).
    """

    clock_check: tuple[int, int] = (0, 0)
    arena_used: int = 0
    arena_size: int = 0
    init_status: int = -1
    cold: dict = field(default_factory=dict)
    k: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    status: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    source: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    qp_iterations: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    feedback: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    prepare: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    phases: np.ndarray = field(default_factory=lambda: np.zeros((0, len(PHASES)), dtype=int))
    u: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    planned_status: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    u_planned: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    faults: dict[str, Fault] = field(default_factory=dict)
    late_allocations: int = -1
    stack_peak: int = 0
    qp_resolves: int = 0
    complete: bool = False

    @property
    def total(self) -> np.ndarray:
        """Clocks of the whole step (feedback + preparation) per step."""
        return self.feedback + self.prepare


def real_of(token: str) -> float:
    """A float from the hex bits of a float32 (8 digits) or float64 (16 digits)."""
    if len(token) == 8:
        return struct.unpack(">f", bytes.fromhex(token))[0]
    if len(token) == 16:
        return struct.unpack(">d", bytes.fromhex(token))[0]
    raise ValueError(f"not an IEEE bit pattern: {token!r}")


def parse(text: str) -> HarnessRun:
    """The harness's output.

    Raises:
        ToolchainError: the output is cut short (no ``E`` line) or malformed.
    """
    run = HarnessRun()
    steps, planned = [], []
    try:
        for line in text.splitlines():
            tok = line.split()
            if not tok:
                continue
            if tok[0] == "K":
                run.clock_check = (int(tok[1]), int(tok[2]))
            elif tok[0] == "A":
                run.arena_used, run.arena_size, _, run.init_status = (int(t) for t in tok[1:5])
            elif tok[0] == "C":
                status, source, qp_it, clocks = (int(t) for t in tok[1:5])
                u = np.array([real_of(t) for t in tok[5:9]])
                run.cold = {"status": status, "source": source, "qp_iterations": qp_it, "clocks": clocks, "u": u}
            elif tok[0] == "S":
                steps.append(([int(t) for t in tok[1:12]], [real_of(t) for t in tok[12:16]]))
            elif tok[0] == "P":
                planned.append(([int(t) for t in tok[1:3]], [real_of(t) for t in tok[3:7]]))
            elif tok[0] == "F":
                vals = [real_of(t) for t in tok[4:12]]
                run.faults[tok[1]] = Fault(int(tok[2]), int(tok[3]), np.array(vals[:4]), np.array(vals[4:]))
            elif tok[0] == "M":
                run.late_allocations, run.stack_peak, run.qp_resolves = int(tok[1]), int(tok[2]), int(tok[3])
            elif tok[0] == "E":
                run.complete = True
    except (ValueError, IndexError) as exc:
        raise ToolchainError(f"the harness's output is malformed ({exc}): {line!r}") from None
    if not run.complete:
        tail = text.strip().splitlines()[-1:] or ["(nothing)"]
        raise ToolchainError(f"the harness stopped before its end; last line: {tail[0]!r}")
    if steps:
        ints = np.array([s[0] for s in steps], dtype=np.int64)
        run.k, run.status, run.source, run.qp_iterations = ints[:, 0], ints[:, 1], ints[:, 2], ints[:, 3]
        run.feedback, run.prepare, run.phases = ints[:, 4], ints[:, 5], ints[:, 6:11]
        run.u = np.array([s[1] for s in steps])
    if planned:
        run.planned_status = np.array([p[0][1] for p in planned], dtype=np.int64)
        run.u_planned = np.array([p[1] for p in planned])
    return run
