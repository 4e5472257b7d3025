"""Compiling an MCU build's C files: in parallel, each object cached by what determines it.

An object's key is the SHA-256 of the compiler (path and ``--version``), its flags, the source and
every header of the include folders (the build's generated folder and DAQP's), and for a host
build at ``-march=native`` what that means on this CPU: the same file
compiled the same way is taken from ``$CRAZYMPC_CACHE/mcu-objects`` (DAQP's sources, and the stage
functions of a configuration built before), never compiled twice.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from pathlib import Path

from crazympc.mcu.toolchain import run, version
from crazympc.solvers.cache import default_cache_dir
from crazympc.solvers.codegen import target_fingerprint


@cache
def _compiler_id(cc: str) -> str:
    return f"{cc}\0{version(cc)}"


def _headers(include_dirs: tuple[Path, ...]) -> bytes:
    h = hashlib.sha256()
    for folder in include_dirs:
        for path in sorted(folder.glob("*.h")):
            h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.digest()


def object_key(cc: str, flags: list[str], source: Path, headers: bytes) -> str:
    h = hashlib.sha256()
    target = target_fingerprint(cc, tuple(flags))  # -march=native: this CPU's instruction set
    for part in (_compiler_id(cc).encode(), "\0".join(flags).encode(), target.encode(), source.read_bytes(), headers):
        h.update(part)
        h.update(b"\0\0")
    return h.hexdigest()[:24]


def compile_objects(
    cc: str, flags: list[str], sources: list[tuple[Path, list[str]]], include_dirs: list[Path], obj: Path, prefix=None
) -> list[Path]:
    """Compile ``sources`` (each with its own extra flags) into ``obj``, in parallel, through the
    object cache; the objects, in order. ``prefix(path, extra)`` names an object (default: its stem).

    Raises:
        ToolchainError: a compile failed.
    """
    obj.mkdir(parents=True, exist_ok=True)
    inc = [f"-I{d}" for d in include_dirs]
    headers = _headers(tuple(include_dirs))
    store = default_cache_dir() / "mcu-objects"
    store.mkdir(parents=True, exist_ok=True)

    def one(item: tuple[Path, list[str]]) -> Path:
        path, extra = item
        o = obj / f"{prefix(path, extra) if prefix else path.stem}.o"
        cached = store / f"{object_key(cc, [*flags, *extra], path, headers)}.o"
        if not cached.is_file():
            tmp = store / f".{cached.name}.{os.getpid()}.{threading.get_ident()}.tmp"
            run([cc, *flags, *inc, *extra, "-c", str(path), "-o", str(tmp)], obj, f"compiling {path.name}")
            os.replace(tmp, cached)
        shutil.copyfile(cached, o)
        return o

    with ThreadPoolExecutor(max_workers=max(1, os.cpu_count() or 1)) as pool:
        return list(pool.map(one, sources))
