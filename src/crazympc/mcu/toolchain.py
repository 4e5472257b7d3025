"""The tools of an MCU build and run: Debian's ``gcc-arm-none-eabi`` + ``libnewlib-arm-none-eabi``
(cross compiler, newlib with semihosting), ``qemu-system-arm`` (the ``netduinoplus2`` board: an
STM32F405, the Crazyflie 2.1's chip), and the host's C compiler.

Compiler flags (:data:`TARGET_FLAGS`): Cortex-M4 with its single-precision FPU, hard-float ABI. The
float32 builds add ``-fsingle-precision-constant`` (a literal such as ``0.5`` in generated code is a
float, not a double that would send the arithmetic to software double) and force-include
``<tgmath.h>`` (``sqrt`` of a float is ``sqrtf``), and build DAQP with its own switch
``DAQP_SINGLE_PRECISION`` (``c_float`` is ``float``).
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from crazympc.errors import CrazyMpcError

#: The Debian packages of the cross toolchain and of QEMU (``apt-get install -y
#: --no-install-recommends ...``).
CROSS_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi")
QEMU_PACKAGES = ("qemu-system-arm",)

TARGET_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
#: newlib-nano with the semihosting system calls (librdimon); the harness brings its own startup.
TARGET_LINK = ("-nostartfiles", "--specs=nano.specs", "--specs=rdimon.specs")
FLOAT32_FLAGS = ("-fsingle-precision-constant", "-include", "tgmath.h")


class ToolchainError(CrazyMpcError, RuntimeError):
    """A tool of the MCU build or run is missing or failed."""


class RamOverflowError(ToolchainError):
    """The firmware's data, bss and stack do not fit the STM32F405's RAM."""


@dataclass(frozen=True)
class Tools:
    """Paths of the tools found (``None``: missing)."""

    cc: str | None
    size: str | None
    nm: str | None
    qemu: str | None
    host_cc: str | None

    def need_cross(self) -> None:
        """Raises ToolchainError naming the Debian packages when the cross toolchain is missing."""
        if self.cc is None or self.size is None or self.nm is None or not newlib_present(self.cc):
            raise ToolchainError(
                "crazympc mcu build needs arm-none-eabi-gcc and newlib: "
                f"apt-get install -y --no-install-recommends {' '.join(CROSS_PACKAGES)}"
            )
        if self.host_cc is None:
            raise ToolchainError("crazympc mcu build needs a host C compiler (gcc) for the float64 reference step")

    def need_qemu(self) -> None:
        """Raises ToolchainError naming the Debian package when QEMU is missing."""
        if self.qemu is None:
            raise ToolchainError(
                f"crazympc mcu run needs qemu-system-arm: apt-get install -y --no-install-recommends {QEMU_PACKAGES[0]}"
            )


def find_tools() -> Tools:
    return Tools(
        cc=shutil.which("arm-none-eabi-gcc"),
        size=shutil.which("arm-none-eabi-size"),
        nm=shutil.which("arm-none-eabi-nm"),
        qemu=shutil.which("qemu-system-arm"),
        host_cc=shutil.which("gcc") or shutil.which("cc"),
    )


def newlib_present(cc: str) -> bool:
    """Whether the cross compiler finds newlib's semihosting library (librdimon)."""
    try:
        proc = subprocess.run(
            [cc, *TARGET_FLAGS, "-print-file-name=librdimon.a"], capture_output=True, text=True, timeout=30, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return proc.returncode == 0 and Path(proc.stdout.strip()).is_file()


def run(cmd: list[str], cwd: Path, what: str, timeout: float = 600.0) -> str:
    """Run a build command; its stdout.

    Raises:
        ToolchainError: it failed (naming ``what`` and the compiler's last line).
    """
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        raise ToolchainError(f"{what} took longer than {timeout:g} s") from None
    except OSError as exc:
        raise ToolchainError(f"{what}: {exc}") from None
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        if any("do not fit in RAM" in ln or "overflowed" in ln for ln in lines):
            raise RamOverflowError(f"{what}: the firmware does not fit the STM32F405's RAM")
        errors = [ln for ln in lines if "error" in ln and not ln.startswith("collect2")] or lines
        raise ToolchainError(f"{what} failed (exit {proc.returncode}): {errors[0] if errors else ''}")
    return proc.stdout


def version(tool: str | None) -> str | None:
    """The first line of ``tool --version``."""
    if tool is None:
        return None
    try:
        out = subprocess.run([tool, "--version"], capture_output=True, text=True, timeout=30, check=False).stdout
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.splitlines()[0].strip() if out else None
