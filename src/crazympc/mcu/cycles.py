"""Cycles on the chip, estimated from the dynamic instruction mix of a QEMU run.

QEMU counts instructions, not cycles. ``crazympc mcu cycles`` runs a short build (4 recorded steps) of
a configuration with QEMU's execution trace (``-d in_asm,exec,nochain``: every translated block's
instructions once, and every execution of a block), counts each instruction class executed, and
prices it with the Cortex-M4's timing (ARM DDI 0439B, Cortex-M4 TRM r0p0, tables 3-1 "Cortex-M4
instruction set summary" and 7-1 "FPU instruction set"):

=======================================  =====  =====
class                                    lower  upper
=======================================  =====  =====
ALU, MUL/MLA, MOV, compare, IT           1 (IT 0)   1
LDR/STR (single; pipelined loads 1)      1      2
LDRD/STRD                                2      3
LDM/STM/PUSH/POP, VLDM/VSTM/VPUSH/VPOP   1+N    1+N
SDIV/UDIV                                2      12
VADD/VSUB/VMUL/VNEG/VABS/VCVT/VCMP/VMOV  1      1
VMLA/VMLS/VFMA/VFMS/VNMLA/VNMLS          3      3
VLDR/VSTR                                1      2
VDIV/VSQRT                               14     14
a branch, taken                          +1     +3   (pipeline refill P = 1..3)
=======================================  =====  =====

and, for the upper bound only, the flash: at 168 MHz it has 5 wait states (RM0090, section 3.5.1),
hidden by the ART accelerator's prefetch and its 64-line x 128-bit instruction cache; each line the
stream touches that a 64-line LRU cache does not hold costs 5 cycles (no credit for the prefetch),
the lower bound assumes the prefetch hides every miss. Data in flash (the constant tables) is
reached through 8 lines of data cache: not modelled (the controller's hot data is in RAM).

The mix is that of the whole short run (init, cold start, the chained and the per-plan steps,
faults), whose work is the step's; the estimate is cycles = instructions x CPI for each bound.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import tempfile
from collections import Counter, OrderedDict
from pathlib import Path

from crazympc.mcu.build import build, read_record
from crazympc.mcu.options import McuOptions, Precision
from crazympc.mcu.run import QEMU_ARGS
from crazympc.mcu.toolchain import ToolchainError, Tools, find_tools
from crazympc.records import jsonable, write_atomic

CYCLE_COST: dict[str, tuple[float, float]] = {
    "alu": (1, 1), "it": (0, 1), "load": (1, 2), "load2": (2, 3), "div": (2, 12), "vfp": (1, 1),
    "vmac": (3, 3), "vload": (1, 2), "vdiv": (14, 14),
}  # fmt: skip
TAKEN_BRANCH = (1, 3)
FLASH_WAIT = 5
ICACHE_LINES = 64
LINE_BYTES = 16

_INSN = re.compile(r"^0x([0-9a-f]+):\s+((?:[0-9a-f]{4} ?){1,2})\s+(\S+)\s*(.*)$")
_TRACE = re.compile(r"^Trace \d+: (0x[0-9a-f]+) \[[0-9a-f]+/([0-9a-f]+)/")
_BRANCH = re.compile(r"^(b|bl|blx|bx|cbz|cbnz|tbb|tbh)(eq|ne|cs|hs|cc|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le|al)?(\.[nw])?$")


def classify(mnemonic: str, operands: str) -> tuple[str, int]:
    """An instruction's cost class, and its register count (LDM-like classes: 1 + N cycles)."""
    m = mnemonic.split(".")[0]
    if m.startswith(("vldm", "vstm", "vpush", "vpop", "ldm", "stm", "push", "pop")):
        regs = operands[operands.find("{") + 1 : operands.find("}")]
        n = sum(_range_len(r.strip()) for r in regs.split(",") if r.strip())
        return "multi", n
    if m.startswith(("vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms")):
        return "vmac", 0
    if m.startswith(("vdiv", "vsqrt")):
        return "vdiv", 0
    if m.startswith(("vldr", "vstr")):
        return "vload", 0
    if m.startswith("v"):
        return "vfp", 0
    if m.startswith(("ldrd", "strd")):
        return "load2", 0
    if m.startswith(("ldr", "str", "ldrex", "strex")):
        return "load", 0
    if m.startswith(("sdiv", "udiv")):
        return "div", 0
    if m.startswith("it"):
        return "it", 0
    return "alu", 0


def _range_len(reg: str) -> int:
    if "-" not in reg:
        return 1
    a, b = reg.split("-")
    return abs(int(re.sub(r"\D", "", b)) - int(re.sub(r"\D", "", a))) + 1


def _cost(cls: str, n: int) -> tuple[float, float]:
    return (1 + n, 1 + n) if cls == "multi" else CYCLE_COST[cls]


class _Block:
    """One translated block: its instructions' costs and classes, its end address, its cache lines."""

    def __init__(self, insns: list[tuple[int, int, str, str]]):
        self.count = 0
        self.lo = self.hi = 0.0
        self.classes: Counter = Counter()
        for _, _, mnem, ops in insns:
            cls, n = classify(mnem, ops)
            lo, hi = _cost(cls, n)
            self.lo += lo
            self.hi += hi
            self.classes[cls] += 1
        self.n = len(insns)
        last = insns[-1]
        self.end = last[0] + last[1]
        self.branches = bool(_BRANCH.match(last[2])) or "pc" in last[3].split(",")[0] or "pc}" in last[3]
        self.lines = sorted(
            {a // LINE_BYTES for a, size, _, _ in insns} | {(a + size - 1) // LINE_BYTES for a, size, _, _ in insns}
        )


def analyse(lines) -> dict:
    """The mix and the cycle bounds of a QEMU ``-d in_asm,exec,nochain`` log (an iterable of lines)."""
    blocks: dict[str, _Block] = {}
    pending: list[tuple[int, int, str, str]] = []
    cache: OrderedDict[int, None] = OrderedDict()
    misses = taken = 0
    prev: _Block | None = None
    for line in lines:
        m = _INSN.match(line)
        if m:
            pending.append((int(m[1], 16), 2 * len(m[2].split()), m[3], m[4]))
            continue
        t = _TRACE.match(line)
        if not t:
            continue
        if pending:
            blocks[t[1]] = _Block(pending)
            pending = []
        b = blocks.get(t[1])
        if b is None:
            continue
        b.count += 1
        if prev is not None and prev.branches and int(t[2], 16) != prev.end:
            taken += 1
        for ln in b.lines:
            if ln in cache:
                cache.move_to_end(ln)
            else:
                misses += 1
                cache[ln] = None
                if len(cache) > ICACHE_LINES:
                    cache.popitem(last=False)
        prev = b
    return _totals(blocks, misses, taken)


def _totals(blocks: dict[str, _Block], misses: int, taken: int) -> dict:
    insns = sum(b.n * b.count for b in blocks.values())
    lo = sum(b.lo * b.count for b in blocks.values()) + TAKEN_BRANCH[0] * taken
    hi = sum(b.hi * b.count for b in blocks.values()) + TAKEN_BRANCH[1] * taken + FLASH_WAIT * misses
    mix: Counter = Counter()
    for b in blocks.values():
        for cls, k in b.classes.items():
            mix[cls] += k * b.count
    if insns == 0:
        raise ToolchainError("the QEMU trace holds no executed instructions")
    return {
        "instructions_traced": insns,
        "cpi_lower": lo / insns,
        "cpi_upper": hi / insns,
        "taken_branches": taken,
        "icache_line_misses": misses,
        "mix": {cls: mix[cls] / insns for cls in sorted(mix)},
    }


def trace(tools: Tools, elf: Path, board: str, timeout: float = 3600.0) -> dict:
    """Run ``elf`` with QEMU's execution trace streamed through a FIFO into :func:`analyse`."""
    with tempfile.TemporaryDirectory(prefix="crazympc-trace-") as tmp:
        fifo = Path(tmp) / "trace"
        os.mkfifo(fifo)
        cmd = [tools.qemu, "-M", board, *QEMU_ARGS, "-d", "in_asm,exec,nochain", "-D", str(fifo), "-kernel", str(elf)]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            with open(fifo, encoding="utf-8", errors="replace") as fh:
                result = analyse(fh)
            proc.wait(timeout=timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
    if proc.returncode != 0:
        raise ToolchainError(f"QEMU's traced run of {elf.name} failed (exit {proc.returncode})")
    return result


def cycles(out: Path, tools: Tools | None = None, progress=print) -> dict:
    """Estimate the CPI of the build in ``out`` from a traced 4-step build of its configuration (in
    ``out/cycles``), and add the cycle figures to ``out/mcu.json``; returns the estimate.

    Raises:
        ConfigError: ``out`` holds no build (:func:`crazympc.mcu.build.read_record`).
        ToolchainError: a tool is missing or failed.
    """
    tools = tools or find_tools()
    tools.need_qemu()
    out = Path(out).resolve()
    record = read_record(out)
    options = McuOptions(
        N=record["N"], h=record["h"], precision=Precision(record["precision"]), preset=record["preset"],
        overrides=tuple(record["overrides"]), opt=record["compile"]["opt"], fly_N=record["flown_with_N"], steps=4,
        qp=record.get("qp", "daqp"),  # records before the Riccati QP were DAQP's
    )  # fmt: skip
    short = build(options, Path(out) / "cycles", tools=tools, progress=progress)
    progress(f"tracing {short['firmware']} on QEMU's {short['board']}")
    est = trace(tools, Path(out) / "cycles" / short["firmware"], short["board"])
    record["cycle_estimate"] = est
    if "instructions_per_step_median" in record:
        med, mx = record["instructions_per_step_median"], record["instructions_per_step_max"]
        record["cycles_per_step_median"] = [med * est["cpi_lower"], med * est["cpi_upper"]]
        record["cycles_per_step_max"] = [mx * est["cpi_lower"], mx * est["cpi_upper"]]
        record["ms_per_step_max_at_168MHz"] = [c / 168e3 for c in record["cycles_per_step_max"]]
    write_atomic(Path(out) / "mcu.json", json.dumps(jsonable(record), indent=2) + "\n")
    return dataclasses.asdict(options) | est
