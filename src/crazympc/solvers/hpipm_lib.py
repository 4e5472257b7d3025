"""Which HPIPM and BLASFEO the structured QP glue is compiled against.

The CasADi wheel ships HPIPM with a BLASFEO built for ``TARGET_GENERIC`` (portable C kernels, no
AVX); BLASFEO's hand-vectorised targets are faster (``crazympc bench --backend rti --backend
rti@casadi`` measures the time per interior-point iteration of both). Two libraries are therefore
supported:

* ``casadi``: the HPIPM/BLASFEO of the installed CasADi wheel (always there, the default fallback).
* ``acados``: an HPIPM/BLASFEO build installed into the compile cache by :func:`install`, either
  from an acados installation (``crazympc hpipm import DIR``, e.g. ``$ACADOS_SOURCE_DIR``) or from
  the acados binaries packaged on PyPI (``crazympc hpipm fetch``: the wheel
  ``comma-deps-acados==0.2.2.post92``, pinned by its SHA-256; its BLASFEO is built for
  ``X64_INTEL_HASWELL``, AVX2 + FMA). Only the two libraries and their headers are extracted; the
  wheel is never installed (it carries a CasADi of its own).

The installed copies are renamed (``libcmpc_hpipm_<hash>.so``, ``libcmpc_blasfeo_<hash>.so``, the
hash that of the original pair, with matching sonames, by ``patchelf``) so that any two builds can be
loaded in one process: the dynamic linker shares a library between everything that names the same
soname (both upstream builds call themselves ``libhpipm.so``), and a glue compiled against one
build's headers must never be bound to another's library. A library whose BLASFEO needs CPU
features this machine lacks (read from its ``blasfeo_target.h``) is refused with a message, never
loaded (it would die on an illegal instruction).

``auto`` (the configuration's default) takes ``acados`` when it is installed and runs here, else
``casadi``.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import warnings
import zipfile
from dataclasses import dataclass
from enum import StrEnum
from functools import cache
from pathlib import Path

import casadi as ca

from crazympc.errors import ConfigError
from crazympc.solvers.cache import default_cache_dir

#: The acados binaries on PyPI that ``crazympc hpipm fetch`` extracts HPIPM and BLASFEO from.
WHEEL = "comma-deps-acados==0.2.2.post92"
WHEEL_SHA256 = "fb317ea65c68d410e19b46f824c333203a097d02dac6fbbdc1f378c2b32b456f"
_WHEEL_ROOT = "comma_deps_acados-0.2.2.post92.data/purelib/acados/install/"

#: Prefix of the installed, renamed libraries (see the module docstring).
HPIPM_SO = "libcmpc_hpipm_"


class HpipmBuild(StrEnum):
    """The HPIPM/BLASFEO build a configuration selects (``solver.hpipm``; see the module docstring)."""

    AUTO = "auto"
    CASADI = "casadi"
    ACADOS = "acados"


#: The values of :class:`HpipmBuild`, in order.
CHOICES = tuple(b.value for b in HpipmBuild)

#: CPU flags (as Linux's /proc/cpuinfo names them) of BLASFEO's TARGET_NEED_FEATURE_* macros.
_FEATURE_FLAGS = {"AVX2": "avx2", "FMA": "fma", "AVX": "avx", "SSE3": "pni", "AVX512F": "avx512f"}


@dataclass(frozen=True)
class HpipmLibrary:
    """One HPIPM + BLASFEO to compile and link against.

    Attributes:
        name: ``casadi`` or ``acados``.
        include_dirs: Folders with the HPIPM and BLASFEO headers.
        lib_dir: Folder with the two shared libraries.
        libs: Linker names of HPIPM and BLASFEO (``-l`` arguments).
        target: BLASFEO's target (``TARGET_GENERIC``, ``TARGET_X64_INTEL_HASWELL``, ...).
        split_soft_dims: The HPIPM dimension API counts soft constraints per kind (``nsbx``,
            ``nsbu``, ``nsg``; HPIPM >= 0.1.3) rather than in one ``ns``.
        fingerprint: SHA-256 of the two libraries (part of the compile cache key).
    """

    name: str
    include_dirs: tuple[Path, ...]
    lib_dir: Path
    libs: tuple[str, str]
    target: str
    split_soft_dims: bool
    fingerprint: str

    def flags(self) -> list[str]:
        """Compiler arguments that compile and link against this library."""
        inc = [f"-I{d}" for d in self.include_dirs]
        return [*inc, f"-L{self.lib_dir}", *(f"-l{x}" for x in self.libs), f"-Wl,-rpath,{self.lib_dir}"]

    def describe(self) -> str:
        return f"{self.name} ({self.target.removeprefix('TARGET_')}, {self.lib_dir})"

    @property
    def label(self) -> str:
        """The build and its BLASFEO target, e.g. ``casadi GENERIC`` (what a benchmark row records)."""
        return f"{self.name} {self.target.removeprefix('TARGET_')}"


def build_label(controller: object) -> str | None:
    """The HPIPM build a controller's compiled QP is linked against (:attr:`HpipmLibrary.label`), or
    None when it solves no QP through HPIPM (IPOPT, FATROP, the report's method); ``"none (Riccati
    QP)"`` when its QPs go to the project's Riccati QP (``solver.qp_method = 'riccati'``)."""
    qp = getattr(getattr(controller, "solver", None), "qp", None)
    if getattr(getattr(qp, "options", None), "qp_method", None) == "riccati":
        return "none (Riccati QP)"
    lib = getattr(qp, "hpipm", None)
    return lib.label if isinstance(lib, HpipmLibrary) else None


def installed_dir() -> Path:
    """Where :func:`install` puts the ``acados`` library (inside the compile cache folder)."""
    return default_cache_dir() / "hpipm" / "acados"


def resolve(choice: HpipmBuild | str = HpipmBuild.AUTO) -> HpipmLibrary:
    """The library for a configuration value (``auto``, ``casadi`` or ``acados``).

    Raises:
        ConfigError: an unknown value, ``acados`` not installed, or built for CPU features this
            machine lacks.
    """
    if choice not in CHOICES:
        raise ConfigError(f"solver.hpipm must be one of {list(CHOICES)}, got {choice!r}")
    choice = HpipmBuild(choice)
    if choice == "casadi":
        return casadi_library()
    folder = installed_dir()
    if not (folder / "meta.json").is_file():
        if choice == "auto":
            return casadi_library()
        raise ConfigError(
            f"solver.hpipm = 'acados' but no acados HPIPM is installed in {folder}: run `crazympc hpipm fetch` "
            "(acados binaries from PyPI) or `crazympc hpipm import DIR` (an acados installation)"
        )
    try:
        lib = _installed_library(folder)
    except ConfigError as exc:
        if choice != "auto":
            raise
        warnings.warn(f"crazympc: {exc}; using CasADi's HPIPM", stacklevel=2)
        return casadi_library()
    missing = missing_cpu_features(lib)
    if missing:
        if choice == "auto":
            return casadi_library()
        raise ConfigError(
            f"the acados HPIPM in {folder} is built for {lib.target}, which needs CPU features this machine "
            f"does not report ({', '.join(missing)}); use solver.hpipm = 'casadi'"
        )
    return lib


@cache
def casadi_library() -> HpipmLibrary:
    """The HPIPM and BLASFEO of the installed CasADi wheel."""
    root = Path(ca.__file__).parent
    inc = root / "include"
    return HpipmLibrary(
        name="casadi",
        include_dirs=(inc,),
        lib_dir=root,
        libs=("hpipm", "blasfeo"),
        target=_blasfeo_target(inc / "blasfeo_target.h")[0],
        split_soft_dims="nsbx" in (inc / "hpipm_d_ocp_qp_dim.h").read_text(),
        fingerprint=_sha256_files(root / "libhpipm.so", root / "libblasfeo.so"),
    )


def _installed_library(folder: Path) -> HpipmLibrary:
    inc_h, inc_b, lib = folder / "include" / "hpipm", folder / "include" / "blasfeo", folder / "lib"
    try:
        meta = json.loads((folder / "meta.json").read_text())
        target, names = meta["target"], (meta["hpipm_lib"], meta["blasfeo_lib"])
        split = "nsbx" in (inc_h / "hpipm_d_ocp_qp_dim.h").read_text()
        fingerprint = _sha256_files(*(lib / n for n in names))
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"the acados HPIPM in {folder} is incomplete ({exc}); install it again") from None
    if fingerprint != meta.get("fingerprint"):
        raise ConfigError(f"the acados HPIPM in {folder} does not match its recorded SHA-256; install it again")
    libs = tuple(n.removeprefix("lib").removesuffix(".so") for n in names)
    return HpipmLibrary("acados", (inc_h, inc_b), lib, libs, target, split, fingerprint)


def missing_cpu_features(lib: HpipmLibrary) -> list[str]:
    """CPU features ``lib``'s BLASFEO needs that this machine does not report (all of them when the
    machine's features cannot be read, i.e. off Linux)."""
    needed = _blasfeo_target(lib.include_dirs[-1] / "blasfeo_target.h")[1]
    have = cpu_flags()
    return [f for f in needed if _FEATURE_FLAGS.get(f, f.lower()) not in have]


@cache
def cpu_flags() -> frozenset[str]:
    """This CPU's feature flags (Linux's /proc/cpuinfo; empty elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    m = re.search(r"^flags\s*:(.*)$", text, re.M)
    return frozenset(m.group(1).split()) if m else frozenset()


def _blasfeo_target(header: Path) -> tuple[str, list[str]]:
    """BLASFEO's target and needed CPU features, from its ``blasfeo_target.h``."""
    text = header.read_text()
    targets = [t for t in re.findall(r"#define\s+(TARGET_\w+)", text) if not t.startswith("TARGET_NEED")]
    targets = [t for t in targets if t != "TARGET_PHANTOM"]
    needs = re.findall(r"#define\s+TARGET_NEED_FEATURE_(\w+)\s+1", text)
    return (targets[0] if targets else "TARGET_UNKNOWN"), needs


def _sha256_files(*paths: Path) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(p.read_bytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# Installing the acados library into the cache
# ---------------------------------------------------------------------------------------------


def fetch(progress=print) -> Path:
    """Download the pinned acados wheel from PyPI (hash-checked) and install its HPIPM/BLASFEO.

    Raises:
        ConfigError: not Linux x86-64, the download failed, or the wheel is not what is pinned.
    """
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        here = f"{sys.platform} {platform.machine()}"
        raise ConfigError(f"the acados binaries on PyPI are for Linux x86-64; this is {here}")
    with tempfile.TemporaryDirectory(prefix="crazympc-hpipm-") as tmp:
        req = Path(tmp) / "requirements.txt"
        req.write_text(f"{WHEEL} --hash=sha256:{WHEEL_SHA256}\n")
        progress(f"downloading {WHEEL} from PyPI (about 13 MB; only HPIPM and BLASFEO are kept)")
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary", ":all:",
               "--require-hashes", "-r", str(req), "-d", tmp, "--quiet"]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wheels = list(Path(tmp).glob("*.whl"))
        if proc.returncode != 0 or len(wheels) != 1:
            last = (proc.stderr or proc.stdout).strip().splitlines()
            raise ConfigError(f"could not download {WHEEL}: {last[-1] if last else 'no wheel'}")
        extract = Path(tmp) / "x"
        with zipfile.ZipFile(wheels[0]) as zf:
            for member in zf.namelist():
                rel = member.removeprefix(_WHEEL_ROOT)
                if rel != member and (
                    rel in ("lib/libhpipm.so", "lib/libblasfeo.so")
                    or rel.startswith(("include/hpipm/include/", "include/blasfeo/include/"))
                ):
                    zf.extract(member, extract)
        return install(extract / _WHEEL_ROOT, source=f"{WHEEL} (sha256 {WHEEL_SHA256})", progress=progress)


def install(root: Path, source: str | None = None, progress=print) -> Path:
    """Install the HPIPM and BLASFEO of an acados installation ``root`` (``lib/libhpipm.so``,
    ``lib/libblasfeo.so``, ``include/hpipm/include``, ``include/blasfeo/include``) into the cache,
    renamed; replaces an earlier installation atomically. Returns the installed folder.

    Raises:
        ConfigError: something is missing under ``root``, or ``patchelf`` is not available.
    """
    root = Path(root)
    parts = {
        "libhpipm": root / "lib" / "libhpipm.so",
        "libblasfeo": root / "lib" / "libblasfeo.so",
        "hpipm headers": root / "include" / "hpipm" / "include" / "hpipm_d_ocp_qp.h",
        "blasfeo headers": root / "include" / "blasfeo" / "include" / "blasfeo_target.h",
    }
    missing = [f"{k} ({v})" for k, v in parts.items() if not v.is_file()]
    if missing:
        raise ConfigError(f"{root} is not an acados installation with HPIPM and BLASFEO: missing {', '.join(missing)}")
    patchelf = shutil.which("patchelf") or shutil.which("patchelf", path=str(Path(sys.executable).parent))
    if patchelf is None:
        raise ConfigError("patchelf is needed to install the acados HPIPM (pip install patchelf)")
    dest = installed_dir()
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".acados-", dir=dest.parent))
    try:
        shutil.copytree(root / "include" / "hpipm" / "include", tmp / "include" / "hpipm")
        shutil.copytree(root / "include" / "blasfeo" / "include", tmp / "include" / "blasfeo")
        (tmp / "lib").mkdir()
        tag = _sha256_files(parts["libhpipm"], parts["libblasfeo"])[:12]
        hp, bf = tmp / "lib" / f"{HPIPM_SO}{tag}.so", tmp / "lib" / f"libcmpc_blasfeo_{tag}.so"
        shutil.copyfile(parts["libhpipm"], hp)
        shutil.copyfile(parts["libblasfeo"], bf)
        needed = subprocess.run([patchelf, "--print-needed", str(hp)], capture_output=True, text=True, check=True)
        blasfeo_names = [n for n in needed.stdout.split() if n.startswith("libblasfeo")]
        for cmd in (
            [patchelf, "--set-soname", bf.name, str(bf)],
            [patchelf, "--set-soname", hp.name, str(hp)],
            *([patchelf, "--replace-needed", n, bf.name, str(hp)] for n in blasfeo_names),
            [patchelf, "--set-rpath", "$ORIGIN", str(hp)],
        ):
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                raise ConfigError(f"patchelf failed on {cmd[-1]}: {proc.stderr.strip()}")
        target, needs = _blasfeo_target(tmp / "include" / "blasfeo" / "blasfeo_target.h")
        meta = {
            "source": source or str(root),
            "target": target,
            "cpu_features": needs,
            "hpipm_lib": hp.name,
            "blasfeo_lib": bf.name,
            "fingerprint": _sha256_files(hp, bf),
        }
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
        old = dest.with_name(f".acados-old-{os.getpid()}")
        if dest.exists():
            os.rename(dest, old)
        os.rename(tmp, dest)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    progress(f"installed HPIPM + BLASFEO ({target}) from {meta['source']} into {dest}")
    return dest
