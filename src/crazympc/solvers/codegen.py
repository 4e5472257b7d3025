"""Generated C with a compile cache.

CasADi functions (and, optionally, hand-written glue C) are generated into one C file, compiled into a
shared library and loaded back. Libraries live in one cache folder, one entry per key, the key being a
hash of everything that determines the binary: the generated source, the extra sources, the compiler,
its flags (with ``-march=native``: the instruction set the compiler picks for this CPU) and the CasADi
version. So:

* a second build of the same problem loads the cached library without calling the compiler;
* two processes building the same entry at once each compile in a private temporary folder and
  publish it with an atomic rename; the loser discards its copy and loads the winner's;
* an entry whose library does not match the SHA-256 recorded beside it (a truncated or corrupted
  file) is deleted and rebuilt, never loaded;
* without a working compiler, :func:`build` returns ``None`` and warns, and callers use the
  uncompiled CasADi functions.

Cache folder: ``$CRAZYMPC_CACHE`` or ``~/.cache/crazympc``. Compiler: ``$CC`` or ``gcc``; flags: ``$CRAZYMPC_CFLAGS`` or
``-O3 -march=native`` where the compiler builds for this CPU, else the portable ``-O3``
(:func:`default_flags`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from crazympc.errors import ConfigError
from crazympc.solvers.cache import default_cache_dir
from crazympc.solvers.hpipm_lib import HpipmLibrary


def default_flags() -> tuple[str, ...]:
    """``$CRAZYMPC_CFLAGS`` split on spaces when set, else :func:`native_flags` of ``$CC`` (or gcc).
    (``-O0`` builds the generated code faster and runs it slower: what the test suite, which builds
    every configuration from a cold cache, uses.)"""
    env = os.environ.get("CRAZYMPC_CFLAGS", "").split()
    return tuple(env) if env else native_flags(os.environ.get("CC", "gcc"))


#: The portable optimisation flags, and those added where the compiler can build for this CPU.
PORTABLE_FLAGS = ("-O3",)
NATIVE_FLAGS = ("-march=native",)


@functools.lru_cache(maxsize=8)
def native_flags(compiler: str) -> tuple[str, ...]:
    """``-O3 -march=native`` when ``compiler`` builds a C file for this machine's CPU with them (gcc
    and clang on x86-64 and most ARM hosts), else the portable ``-O3``. Probed once per process.

    ``-march=native`` lets the compiler use the CPU's vector and fused multiply-add instructions: the
    generated code's last bits change with FMA contraction (not bit for bit the ``-O0`` numbers; the
    same steps to a tolerance, ``test_the_native_build_flies_the_same_steps_as_the_portable_one``),
    and its libraries run only on CPUs like this one (the cache key holds :func:`target_fingerprint`).
    """
    flags = (*PORTABLE_FLAGS, *NATIVE_FLAGS)
    return flags if _compiles(compiler, flags) else PORTABLE_FLAGS


def _compiles(compiler: str, flags: tuple[str, ...]) -> bool:
    """Whether ``compiler`` compiles a one-line C file to an object with ``flags``."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "probe.c"
        src.write_text("int crazympc_probe(int x) { return 2 * x; }\n")
        try:
            proc = subprocess.run(
                [compiler, *flags, "-c", str(src), "-o", str(Path(tmp) / "probe.o")],
                capture_output=True, timeout=60, check=False,
            )  # fmt: skip
        except (OSError, subprocess.TimeoutExpired):
            return False
        return proc.returncode == 0


@functools.lru_cache(maxsize=8)
def target_fingerprint(compiler: str, flags: tuple[str, ...]) -> str:
    """What ``-march=native`` (or ``-mcpu``/``-mtune=native``) means for ``compiler`` on this CPU: the
    compiler's verbose preprocessing output (gcc's expanded ``-march=znver3 -mavx2 ...``, clang's
    ``-target-cpu``), so that a cache shared between machines never loads a library built for another
    CPU. Empty when no flag asks for the native target."""
    native = [f for f in flags if f.endswith("=native")]
    if not native:
        return ""
    try:
        proc = subprocess.run(
            [compiler, *native, "-E", "-v", "-x", "c", os.devnull],
            capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return "unknown-native-target"
    lines = [ln for ln in proc.stderr.splitlines() if "cc1" in ln or "-target-cpu" in ln]
    return "\n".join(lines) or proc.stderr


@dataclass(frozen=True)
class CompileOptions:
    """How generated code is compiled.

    Attributes:
        enabled: Compile at all (False: always use the uncompiled CasADi functions).
        compiler: C compiler command (``$CC`` or ``gcc``).
        flags: Optimisation and code flags (:func:`default_flags`; ``-fPIC -shared`` are always added).
        cache_dir: Cache folder (``None``: :func:`default_cache_dir`).
        timeout: Longest a compile may take, s.
    """

    enabled: bool = True
    compiler: str = field(default_factory=lambda: os.environ.get("CC", "gcc"))
    flags: tuple[str, ...] = field(default_factory=default_flags)
    cache_dir: Path | None = None
    timeout: float = 300.0

    def folder(self) -> Path:
        return Path(self.cache_dir) if self.cache_dir is not None else default_cache_dir()


@dataclass(frozen=True)
class CompiledLibrary:
    """A loaded shared library of generated code.

    Attributes:
        path: The ``.so`` file.
        key: Cache key (hash).
        from_cache: True when it was loaded without compiling.
        compile_time: Seconds spent generating and compiling (0 for a cache hit).
        load_time: Seconds spent finding, checking and loading.
    """

    path: Path
    key: str
    from_cache: bool
    compile_time: float
    load_time: float

    def function(self, name: str) -> ca.Function:
        """A CasADi function of the library, by name."""
        return ca.external(name, str(self.path))


#: Number of compiler invocations in this process (for tests and benchmarks).
COMPILER_CALLS = {"count": 0}


def build(
    name: str,
    functions: list[ca.Function],
    options: CompileOptions | None = None,
    extra_c: str = "",
    hpipm: HpipmLibrary | None = None,
) -> CompiledLibrary | None:
    """Generate, compile (or fetch from the cache) and load ``functions`` as one library.

    Args:
        name: Library name (a readable prefix of the cache entry).
        functions: CasADi functions to generate; loaded back by their names.
        options: Compile settings.
        extra_c: Hand-written C appended to the generated file (glue using the generated functions).
        hpipm: Compile and link against this HPIPM and BLASFEO (see :mod:`crazympc.solvers.hpipm_lib`).

    Returns:
        The loaded library, or ``None`` (with a warning) when compiling is disabled or failed.
    """
    opts = options or CompileOptions()
    if not opts.enabled:
        return None
    t0 = time.perf_counter()
    source = _generate(name, functions) + ("\n" + extra_c if extra_c else "")
    cmd_tail = _flags(opts, hpipm)
    libraries = "" if hpipm is None else hpipm.fingerprint
    key = _key(name, source, opts.compiler, cmd_tail, libraries + target_fingerprint(opts.compiler, opts.flags))
    folder = opts.folder()
    entry = folder / f"{name}-{key}"
    lib = entry / f"lib{name}.so"
    if _valid(entry, lib):
        return CompiledLibrary(lib, key, True, 0.0, time.perf_counter() - t0)
    if entry.exists():
        warnings.warn(f"crazympc: cache entry {entry} is corrupted; rebuilding it", stacklevel=2)
        shutil.rmtree(entry, ignore_errors=True)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{name}-{key}-", dir=folder))
    except OSError as exc:
        warnings.warn(f"crazympc: cache folder {folder} is not usable ({exc}); using uncompiled code", stacklevel=2)
        return None
    try:
        c_file = tmp / f"{name}.c"
        c_file.write_text(source)
        so_file = tmp / lib.name
        t_c = time.perf_counter()
        err = _compile(opts, c_file, so_file, cmd_tail)
        if err is not None:
            warnings.warn(f"crazympc: compiling {name} failed ({err}); using uncompiled code", stacklevel=2)
            return None
        compile_time = time.perf_counter() - t_c
        meta = {
            "name": name,
            "key": key,
            "sha256": _sha256(so_file),
            "compiler": opts.compiler,
            "flags": cmd_tail,
            "casadi": ca.__version__,
            "compile_time_s": compile_time,
        }
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
        try:
            os.rename(tmp, entry)
        except OSError:
            pass  # another process published the same entry first: use it
        if not _valid(entry, lib):
            warnings.warn(f"crazympc: cache entry {entry} could not be published; using uncompiled code", stacklevel=2)
            return None
        return CompiledLibrary(lib, key, False, compile_time, time.perf_counter() - t0)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _generate(name: str, functions: list[ca.Function]) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            gen = ca.CodeGenerator(f"{name}.c", {"with_header": False, "casadi_int": "long long int"})
            for f in functions:
                gen.add(f)
            gen.generate()
            return Path(f"{name}.c").read_text()
        finally:
            os.chdir(cwd)


def _flags(opts: CompileOptions, hpipm: HpipmLibrary | None) -> list[str]:
    if any(not isinstance(f, str) for f in opts.flags):
        raise ConfigError(f"compile flags must be strings, got {opts.flags!r}")
    tail = [*opts.flags, "-fPIC", "-shared"]
    if hpipm is not None:
        tail += hpipm.flags()
    return [*tail, "-lm"]


def _key(name: str, source: str, compiler: str, tail: list[str], libraries: str = "") -> str:
    h = hashlib.sha256()
    for part in (name, source, compiler, " ".join(tail), ca.__version__, libraries):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def _compile(opts: CompileOptions, c_file: Path, so_file: Path, tail: list[str]) -> str | None:
    cmd = [opts.compiler, str(c_file), "-o", str(so_file), *tail]
    COMPILER_CALLS["count"] += 1
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=opts.timeout, check=False)
    except FileNotFoundError:
        return f"compiler {opts.compiler!r} not found"
    except subprocess.TimeoutExpired:
        return f"compiler took longer than {opts.timeout:g} s"
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        return f"{opts.compiler} exit {proc.returncode}: {lines[-1] if lines else ''}"
    return None


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _valid(entry: Path, lib: Path) -> bool:
    try:
        meta = json.loads((entry / "meta.json").read_text())
        return lib.is_file() and meta.get("sha256") == _sha256(lib)
    except (OSError, ValueError):
        return False
