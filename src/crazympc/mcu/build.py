"""``crazympc mcu build``: record the sequence, generate the C, compile it for the host and for the
STM32F405, and write what is known before running (``mcu.json``, ``sequence.npz``, ``host_float64.txt``).

The build folder holds the generated sources (``src/``), the objects (``obj-host-*/``, ``obj-target/``),
``firmware.elf`` and its map, and the host's run of the same harness in double (the reference the MCU's
inputs are compared with). With ``qp = daqp``, DAQP's sources are compiled from the compile cache, never
copied here; the default QP (``riccati``) is the project's own file.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from crazympc.mcu.compile import compile_objects
from crazympc.mcu.daqp_source import DAQP_SDIST_SHA256, DAQP_VERSION, c_sources, daqp_dir
from crazympc.mcu.generate import SolverConstants, solver_constants, write_sources
from crazympc.mcu.harness import HarnessRun, parse
from crazympc.mcu.options import McuOptions, Precision, qp_sources
from crazympc.mcu.report import host_comparison, write_report
from crazympc.mcu.sequence import Sequence, record
from crazympc.mcu.toolchain import (
    FLOAT32_FLAGS,
    TARGET_FLAGS,
    TARGET_LINK,
    RamOverflowError,
    Tools,
    find_tools,
    run,
    version,
)
from crazympc.records import prepare_out_dir
from crazympc.runner import build_dynamics, build_ocp, build_transcription
from crazympc.solvers.codegen import default_flags
from crazympc.solvers.sqp_options import QpMethod

#: The controller's own objects (not the harness, the platform or the recorded sequence), besides its
#: QP's (:func:`~crazympc.mcu.options.qp_sources`).
CONTROLLER_OBJECTS = ("cmpc_stage", "cmpc_problem", "mcu_rti")
#: DAQP's allocations, routed to the static arena of ``mcu_qp_daqp.c``.
ARENA_DEFINES = ("-Dmalloc=cmpc_arena_malloc", "-Dcalloc=cmpc_arena_calloc", "-Drealloc=cmpc_arena_realloc",
                 "-Dfree=cmpc_arena_free")  # fmt: skip


def host_flags() -> tuple[str, ...]:
    """The host builds' flags: the generated code's (:func:`~crazympc.solvers.codegen.default_flags`)
    and GNU C11."""
    return (*default_flags(), "-std=gnu11")


#: The RAM of the linker script (the chip's 128 KB SRAM + 64 KB CCM; QEMU models them as one).
RAM_BYTES = 192 * 1024


def build(options: McuOptions, out: Path, tools: Tools | None = None, progress=print) -> dict:
    """Record, generate, compile and check one MCU build into ``out``; returns the ``mcu.json`` record.

    Raises:
        ConfigError: a bad option or configuration.
        ToolchainError: a tool is missing or a compile failed.
        DaqpSourceError: DAQP's sdist could not be fetched.
        SolverError: the recorded closed loop or the Python step failed.
    """
    tools = tools or find_tools()
    tools.need_cross()
    cfg = options.config()
    fly = options.fly_config()
    out = prepare_out_dir(out).resolve()
    daqp = daqp_dir() if options.qp is QpMethod.DAQP else None
    t0 = time.perf_counter()
    progress(f"recording {options.steps} closed-loop steps ({options.label()})")
    nlp = build_transcription(cfg).transcribe(build_ocp(cfg, build_dynamics(cfg)))
    seq = record(fly, cfg, options.steps)
    save_sequence(seq, out / "sequence.npz")
    t_record = time.perf_counter() - t0
    correction = cfg.solver.sqp().rti_correction
    consts = {p: solver_constants(p, correction) for p in {Precision.FLOAT64, options.precision}}
    src = out / "src"
    files = {p: write_sources(src / p.value, nlp, seq, p, c, options.qp) for p, c in consts.items()}
    progress("compiling and running the host's float64 step")
    host64 = host_run(
        tools, src / "float64", daqp, files[Precision.FLOAT64], Precision.FLOAT64, out / "obj-host-float64"
    )
    (out / "host_float64.txt").write_text(host64[1])
    used = host64[0].arena_used
    if options.precision is Precision.FLOAT32 and daqp is not None:
        used = arena_size(tools, src / "float32", daqp, Precision.FLOAT32, out / "obj-host-float32")
    arena = (used + 63) // 64 * 64
    progress(f"cross-compiling firmware.elf ({options.opt}, QP arena {arena} bytes)")
    target_src, target_files = src / options.precision.value, files[options.precision]
    try:
        elf = target_build(tools, target_src, daqp, target_files, options, arena, out, "netduinoplus2")
        board, fits = "netduinoplus2", True
    except RamOverflowError:
        (out / BOARDS["netduinoplus2"][2]).unlink(missing_ok=True)
        progress(f"firmware.elf does not fit the STM32F405's {RAM_BYTES // 1024} KB of RAM: built for mps2-an386")
        elf = target_build(tools, target_src, daqp, target_files, options, arena, out, "mps2-an386")
        board, fits = "mps2-an386", False
    sizes = {
        "board": board,
        "firmware": elf.name,
        "fits_stm32f405_ram": fits,
        **target_sizes(tools, elf, out / "obj-target", options.qp),
    }
    record_ = {
        "target": "STM32F405 (Cortex-M4F, 168 MHz)",
        "precision": options.precision.value,
        "N": options.N,
        "h": options.h,
        "preset": options.preset.value,
        "overrides": list(options.overrides),
        "nlp": nlp.description,
        "soft_bounds": nlp.ocp.soft is not None,
        "steps": seq.steps,
        "flown_with_N": fly.transcription.N,
        "compile": _compile_record(tools, options, consts[options.precision]),
        "qp": options.qp.value,
        **({"daqp": {"version": DAQP_VERSION, "sdist_sha256": DAQP_SDIST_SHA256}} if daqp is not None else {}),
        **sizes,
        "qp_arena_bytes": arena,
        "host_float64": host_comparison(host64[0], seq),
        "record_seconds": t_record,
        "build_seconds": time.perf_counter() - t0,
    }
    write_report(out, record_, options)
    return record_


def save_sequence(seq: Sequence, path: Path) -> None:
    arrays = {k: getattr(seq, k) for k in ("x", "x_ref", "u_python", "plans_x", "plans_u")}
    np.savez(path, first=seq.first, **arrays)


def load_sequence(path: Path) -> Sequence:
    with np.load(path) as d:
        return Sequence(**{k: d[k] for k in ("x", "x_ref", "u_python", "plans_x", "plans_u")}, first=int(d["first"]))


def _c_flags(precision: Precision) -> list[str]:
    return ["-DDAQP_SINGLE_PRECISION", *FLOAT32_FLAGS] if precision is Precision.FLOAT32 else []


def _compile_objects(
    cc: str, flags: list[str], src: Path, daqp: Path | None, files: list[str], obj: Path
) -> list[Path]:
    """Compile the build's files and, with ``daqp``, DAQP's (its allocations routed to the arena) into
    ``obj``."""
    sources = [(src / f, []) for f in files]
    include = [src]
    if daqp is not None:
        sources += [(p, list(ARENA_DEFINES)) for p in c_sources(daqp)]
        include.append(daqp / "include")
    name = lambda path, extra: ("daqp_" if extra else "") + path.stem  # noqa: E731
    return compile_objects(cc, flags, sources, include, obj, prefix=name)


def host_run(
    tools: Tools, src: Path, daqp: Path | None, files: list[str], precision: Precision, obj: Path
) -> tuple[HarnessRun, str]:
    """Compile the harness for the host in ``precision`` and run it: (parsed run, its output)."""
    flags = [*host_flags(), "-DCMPC_PROFILE", *_c_flags(precision)]
    objects = _compile_objects(tools.host_cc, flags, src, daqp, [*files, "mcu_platform_host.c"], obj)
    exe = obj / "harness"
    run([tools.host_cc, *map(str, objects), "-lm", "-o", str(exe)], obj, "linking the host harness")
    text = run([str(exe)], obj, "the host harness", timeout=600)
    return parse(text), text


def arena_size(tools: Tools, src: Path, daqp: Path, precision: Precision, obj: Path) -> int:
    """Bytes DAQP allocates at init in ``precision``, measured on the host (``mcu_size.c``): an upper
    bound of the target's (its pointers are 4 bytes, the host's 8)."""
    flags = [*host_flags(), *_c_flags(precision)]
    objects = _compile_objects(tools.host_cc, flags, src, daqp, ["cmpc_problem.c", "mcu_qp_daqp.c", "mcu_size.c"], obj)
    exe = obj / "size"
    run([tools.host_cc, *map(str, objects), "-lm", "-o", str(exe)], obj, "linking the arena sizing program")
    return int(run([str(exe)], obj, "the arena sizing program").split()[1])


#: The QEMU boards: the STM32F405's (netduinoplus2), and a Cortex-M4F board with 4 MB of RAM
#: (mps2-an386) on which a build too large for the STM32F405 is run to count its instructions.
BOARDS = {
    "netduinoplus2": ("mcu_platform_stm32.c", "stm32f405.ld", "firmware.elf"),
    "mps2-an386": ("mcu_platform_mps2.c", "mps2_an386.ld", "firmware-mps2-an386.elf"),
}


def target_build(
    tools: Tools, src: Path, daqp: Path | None, files: list[str], options: McuOptions, arena: int, out: Path, board: str
) -> Path:
    """Cross-compile the firmware of ``board`` (harness, platform, controller, its QP) into ``out``.

    Raises:
        RamOverflowError: it does not fit the board's RAM.
    """
    platform, script, name = BOARDS[board]
    flags = [*TARGET_FLAGS, options.opt, "-std=gnu11", "-ffunction-sections", "-fdata-sections",
             "-DCMPC_PROFILE", f"-DCMPC_ARENA_BYTES={arena}", *_c_flags(options.precision)]  # fmt: skip
    objects = _compile_objects(tools.cc, flags, src, daqp, [*files, "mcu_startup.c", platform], out / "obj-target")
    elf = out / name
    link = [tools.cc, *TARGET_FLAGS, *TARGET_LINK, f"-T{src / script}",
            f"-Wl,--defsym=CMPC_STACK_BYTES={options.stack_bytes}", "-Wl,--gc-sections",
            f"-Wl,-Map={elf.with_suffix('.map')}", *map(str, objects), "-lm", "-o", str(elf)]  # fmt: skip
    run(link, out, f"linking {name}")
    return elf


def target_sizes(tools: Tools, elf: Path, obj: Path, qp: QpMethod) -> dict:
    """Flash and RAM of ``firmware.elf`` (``arm-none-eabi-size``, Berkeley format: flash = text +
    data, RAM = data + bss; the stack region is not counted there, its measured peak is added by
    the run), the controller's own RAM (its objects' data + bss, with ``qp``'s) and whether it calls
    malloc."""
    text, data, bss = (
        int(v) for v in run([tools.size, str(elf)], obj, "arm-none-eabi-size").splitlines()[1].split()[:3]
    )
    names = [*CONTROLLER_OBJECTS, *(Path(f).stem for f in qp_sources(qp))]
    daqp = sorted(obj.glob("daqp_*.o")) if qp is QpMethod.DAQP else []
    controller = [obj / f"{name}.o" for name in names] + daqp
    rows = run([tools.size, *map(str, controller)], obj, "arm-none-eabi-size").splitlines()[1:]
    ctrl_ram = sum(int(r.split()[1]) + int(r.split()[2]) for r in rows)
    undefined = run([tools.nm, "-u", *map(str, controller)], obj, "arm-none-eabi-nm").split()
    heap = sorted({s for s in undefined if s in ("malloc", "calloc", "realloc", "free", "_malloc_r", "_sbrk")})
    return {
        "flash_bytes": text + data,
        "ram_bytes": data + bss,
        "size": {"text": text, "data": data, "bss": bss},
        "controller_ram_bytes": ctrl_ram,
        "controller_heap_symbols": heap,
    }


def _compile_record(tools: Tools, options: McuOptions, consts: SolverConstants) -> dict:
    return {
        "cross_compiler": version(tools.cc),
        "host_compiler": version(tools.host_cc),
        "opt": options.opt,
        "flags": [*TARGET_FLAGS, options.opt, *(_c_flags(options.precision))],
        "stack_bytes": options.stack_bytes,
        "qp_iter_max": consts.qp_iter_max,
        **({"qp_primal_tol": consts.qp_primal_tol} if options.qp is QpMethod.DAQP else {"qp_tol": consts.riccati_tol}),
    }


def read_record(out: Path) -> dict:
    """The ``mcu.json`` a build wrote into ``out``."""
    return json.loads((Path(out) / "mcu.json").read_text())
