"""``crazympc mcu run``: run a build's ``firmware.elf`` under QEMU and compare it with the host.

QEMU's ``netduinoplus2`` board is an STM32F405; ``-icount shift=0`` makes its virtual clock advance
1 ns per instruction, so the harness's TIM2 (1 GHz in QEMU's model, prescaler 0) counts instructions:
the harness checks that on a loop of known length at every run (``instruction_clock_check``). A
build too large for its RAM runs on ``mps2-an386`` (the same Cortex-M4F core, 4 MB of RAM), whose
25 MHz timer counts instructions to within 40. Semihosting carries the
harness's output to stdout.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

from crazympc.errors import ConfigError
from crazympc.mcu.build import read_record
from crazympc.mcu.harness import HarnessRun, parse
from crazympc.mcu.options import McuOptions, Precision
from crazympc.mcu.report import mcu_summary, write_report
from crazympc.mcu.toolchain import ToolchainError, Tools, find_tools

QEMU_ARGS = ("-nographic", "-semihosting-config", "enable=on,target=native", "-icount", "shift=0")


def qemu(tools: Tools, elf: Path, board: str = "netduinoplus2", timeout: float = 1800.0) -> str:
    """Run ``elf`` on QEMU's ``board``; its semihosted output.

    Raises:
        ToolchainError: QEMU failed or took longer than ``timeout`` s.
    """
    cmd = [tools.qemu, "-M", board, *QEMU_ARGS, "-kernel", str(elf)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        raise ToolchainError(f"QEMU ran {elf.name} for longer than {timeout:g} s") from None
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        raise ToolchainError(f"QEMU failed on {elf.name} (exit {proc.returncode}): {lines[-1] if lines else ''}")
    return proc.stdout


def run(out: Path, tools: Tools | None = None, progress=print) -> dict:
    """Run the build in ``out`` under QEMU, compare it with the host's float64 step, and complete
    ``out/mcu.json``; returns the record.

    Raises:
        ConfigError: ``out`` holds no build.
        ToolchainError: QEMU is missing or failed, or the harness's output is incomplete.
    """
    tools = tools or find_tools()
    tools.need_qemu()
    out = Path(out).resolve()
    if not ((out / "mcu.json").is_file() and (out / "host_float64.txt").is_file()):
        raise ConfigError(f"{str(out)!r} holds no MCU build: run `crazympc mcu build --out {out}` first")
    record = read_record(out)
    elf = out / record["firmware"]
    if not elf.is_file():
        raise ConfigError(f"{str(out)!r} holds no {record['firmware']}: run `crazympc mcu build --out {out}` again")
    options = McuOptions(
        N=record["N"], h=record["h"], precision=Precision(record["precision"]), preset=record["preset"],
        overrides=tuple(record["overrides"]), steps=record["steps"], opt=record["compile"]["opt"],
        fly_N=record["flown_with_N"],
    )  # fmt: skip
    progress(f"running {elf} on QEMU's {record['board']} ({options.label()})")
    t0 = time.perf_counter()
    text = qemu(tools, elf, record["board"])
    (out / "qemu.txt").write_text(text)
    mcu: HarnessRun = parse(text)
    host = parse((out / "host_float64.txt").read_text())
    record = {**record, **mcu_summary(mcu, host, record), "qemu_seconds": time.perf_counter() - t0}
    record["build_provenance"] = record.pop("provenance", None)
    write_report(out, record, options)
    return read_record(out)
