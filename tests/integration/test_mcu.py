"""``crazympc mcu``: the RTI step cross-compiled for the STM32F405 and run under QEMU.

The builds (float32 with the default preset's soft bounds; float64 with hard bounds; float64 with
DAQP's QP) each run a short recorded closed loop under QEMU (the Riccati QP's C files on violated soft
bounds: tests/integration/test_riccati_qp.py, on the host). They need Debian's gcc-arm-none-eabi,
libnewlib-arm-none-eabi and qemu-system-arm, and DAQP's build its sdist from PyPI: without them the tests skip
with the reason, except with ``CRAZYMPC_REQUIRE_MCU=1`` (CI), where they fail.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.errors import ConfigError
from crazympc.mcu.build import build
from crazympc.mcu.daqp_source import DaqpSourceError, daqp_dir
from crazympc.mcu.harness import parse, real_of
from crazympc.mcu.options import McuOptions
from crazympc.mcu.run import run
from crazympc.mcu.toolchain import ToolchainError, Tools, find_tools

REQUIRED = os.environ.get("CRAZYMPC_REQUIRE_MCU") == "1"

#: The fields every mcu.json carries.
FIELDS = ("target", "precision", "N", "h", "flash_bytes", "ram_bytes", "steps", "instructions_per_step_median",
          "instructions_per_step_max", "max_abs_du_krpm", "provenance")  # fmt: skip


def _toolchain(daqp: bool = False) -> Tools:
    """The tools (and with ``daqp`` DAQP's sources), or a skip (a failure with CRAZYMPC_REQUIRE_MCU=1)
    naming what is missing."""
    tools = find_tools()
    try:
        tools.need_cross()
        tools.need_qemu()
        if daqp:
            daqp_dir()
    except (ToolchainError, DaqpSourceError) as exc:
        if REQUIRED:
            pytest.fail(f"CRAZYMPC_REQUIRE_MCU=1 but {exc}")
        pytest.skip(str(exc))
    return tools


def _build_and_run(tmp_path: Path, **options) -> tuple[dict, Path]:
    tools = _toolchain(daqp=options.get("qp") == "daqp")
    out = tmp_path / "mcu"
    build(McuOptions(**options), out, tools=tools, progress=lambda m: None)
    return run(out, tools=tools, progress=lambda m: None), out


def test_float32_step_on_qemu_matches_the_host_and_the_host_matches_python(tmp_path):
    """N = 10, float32, the default preset (soft state bounds), 12 recorded steps flown by the same controller."""
    record, out = _build_and_run(tmp_path, N=10, steps=12, fly_N=10)
    assert all(key in record for key in FIELDS), sorted(set(FIELDS) - set(record))
    assert record == json.loads((out / "mcu.json").read_text())
    assert record["precision"] == "float32" and record["N"] == 10 and record["steps"] == 12
    assert record["soft_bounds"] and record["statuses"] == [0]
    # The clock counts instructions: a loop of 20000 instructions reads 20000 (+-1 for the reads).
    check = record["instruction_clock_check"]
    assert check["instructions"] == 20000 and abs(check["counted"] - 20000) <= 1
    # Every step's input from the same plan as the host's float64 step, within the bound
    # (measured: 0.0007 krpm at most with the Riccati QP; 0.027 with DAQP's condensed one).
    assert record["qp"] == "riccati"
    assert record["max_abs_du_krpm"] <= 0.05
    # The host's float64 C step equals the Python RTI step (HPIPM stopped at 1e-10) step by step:
    # measured 8e-10 krpm at most; 1e-8 leaves a margin for HPIPM's residual tolerance.
    assert record["host_float64"]["max_abs_du_vs_python_krpm"] <= 1e-8
    # No heap: the Riccati QP's memory is static, nothing is allocated after init, and the
    # controller's objects reference no allocator.
    assert record["allocations_after_init"] == 0 and record["controller_heap_symbols"] == []
    assert record["qp_arena_bytes_used"] == 0 and "daqp" not in record
    assert record["flash_bytes"] > record["ram_bytes"]
    assert record["ram_total_bytes"] == record["ram_bytes"] + record["stack_bytes_peak"] > record["ram_bytes"]
    assert record["instructions_per_step_max"] >= record["instructions_per_step_median"] > 1e5
    assert record["faults"]["nonfinite"] == {"status": 2, "source": 1, "applied_expected": True}


def test_float64_step_on_qemu_equals_the_host_and_a_failed_qp_is_not_applied(tmp_path):
    """N = 5, float64, hard state bounds (``ocp.soft = false``), 4 recorded steps; then a state far
    outside the velocity bound (the QP is infeasible) and a non-finite state."""
    record, _ = _build_and_run(tmp_path, N=5, precision="float64", steps=4, fly_N=5, overrides=("ocp.soft=false",))
    assert record["precision"] == "float64" and not record["soft_bounds"] and record["statuses"] == [0]
    # Software double on the Cortex-M4 and the host's double give the same inputs (measured: bit for bit).
    assert record["max_abs_du_krpm"] <= 1e-9 and record["max_abs_du_chained_krpm"] <= 1e-9
    assert record["host_float64"]["max_abs_du_vs_python_krpm"] <= 1e-8
    # An infeasible QP is reported (CMPC_MCU_QP_FAILED = 1) and its solution not applied: the input is
    # the previous plan's next one (CMPC_MCU_FROM_PLAN = 1), exactly.
    assert record["faults"]["infeasible"] == {"status": 1, "source": 1, "applied_expected": True}
    assert record["faults"]["nonfinite"] == {"status": 2, "source": 1, "applied_expected": True}
    assert record["allocations_after_init"] == 0


def test_the_daqp_qp_gives_the_python_step(tmp_path):
    """The other QP solver (``--qp daqp``: condensed, DAQP from its sdist), N = 5, float64, the default
    preset's soft bounds, 8 recorded steps."""
    record, _ = _build_and_run(tmp_path, N=5, precision="float64", steps=8, fly_N=5, qp="daqp")
    assert record["qp"] == "daqp" and record["daqp"]["version"] and record["statuses"] == [0]
    assert record["host_float64"]["max_abs_du_vs_python_krpm"] <= 1e-8
    assert record["max_abs_du_krpm"] <= 1e-9
    # DAQP's workspace comes from the static arena at init; nothing is allocated after it.
    assert 0 < record["qp_arena_bytes_used"] <= record["qp_arena_bytes"]
    assert record["allocations_after_init"] == 0 and record["controller_heap_symbols"] == []


def test_bad_options_name_the_value():
    with pytest.raises(ConfigError, match="mcu N must be an integer from 1 to 60, got 0"):
        McuOptions(N=0)
    with pytest.raises(ConfigError, match=r"mcu h must be a positive number of seconds, got -0\.05"):
        McuOptions(h=-0.05)
    with pytest.raises(ConfigError, match=r"mcu precision must be one of \['float32', 'float64'\], got 'float16'"):
        McuOptions(precision="float16")
    with pytest.raises(ConfigError, match="mcu qp must be one of \\['riccati', 'daqp'\\], got 'osqp'"):
        McuOptions(qp="osqp")
    with pytest.raises(ConfigError, match=r"--set 'ocp.nope=1' \[ocp\]: unknown key\(s\) \['nope'\]"):
        McuOptions(overrides=("ocp.nope=1",)).config()
    with pytest.raises(ConfigError, match="flies set-point tasks only"):
        McuOptions(overrides=('task.path="circle"',)).config()


def test_the_command_line_names_a_bad_value_and_a_missing_build(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["mcu", "build", "--out", str(tmp_path / "x"), "--precision", "float16"])
    assert res.exit_code == 2 and "mcu precision must be one of ['float32', 'float64'], got 'float16'" in res.output
    res = runner.invoke(app, ["mcu", "build", "--out", str(tmp_path / "x"), "--N", "0"])
    assert res.exit_code == 2 and "mcu N must be an integer from 1 to 60, got 0" in res.output
    res = runner.invoke(app, ["mcu", "run", "--out", str(tmp_path / "empty")])
    assert res.exit_code == 2 and "holds no MCU build" in res.output
    assert not (tmp_path / "x").exists()


def test_a_missing_toolchain_names_the_debian_packages():
    none = Tools(cc=None, size=None, nm=None, qemu=None, host_cc="gcc")
    with pytest.raises(ToolchainError, match="apt-get install -y --no-install-recommends gcc-arm-none-eabi "
                       "libnewlib-arm-none-eabi"):  # fmt: skip
        none.need_cross()
    with pytest.raises(ToolchainError, match="apt-get install -y --no-install-recommends qemu-system-arm"):
        none.need_qemu()


def test_the_harness_output_is_read_exactly():
    bits = struct.pack(">d", np.pi).hex()
    assert real_of(bits) == np.pi and real_of(struct.pack(">f", 0.1).hex()) == np.float32(0.1)
    with pytest.raises(ToolchainError, match="stopped before its end"):
        parse("B N=10\nK 20000 20000\n")
