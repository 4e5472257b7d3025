"""DAQP's C sources, from its PyPI sdist, pinned and checked, extracted into the compile cache.

DAQP (a dual active-set QP solver, D. Arnström et al., https://github.com/darnstrom/daqp) ships its C
sources in the sdist of its Python package: ``pip download --no-binary :all: --no-deps
daqp==0.11.0`` (with ``--require-hashes``: the SHA-256 below). Only ``csrc/src/*.c``,
``csrc/include/*.h`` and the licence are kept, in ``$CRAZYMPC_CACHE/daqp-0.11.0-<sha>/``; nothing of
DAQP is part of this repository. A folder whose files do not match the manifest written at
extraction is extracted again.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from crazympc.errors import CrazyMpcError
from crazympc.solvers.cache import default_cache_dir

DAQP_VERSION = "0.11.0"
#: SHA-256 of ``daqp-0.11.0.tar.gz`` on PyPI.
DAQP_SDIST_SHA256 = "2f27baf18d2acca14186498e651b34e0bed455627e777d3fd8ba655e7e40f920"

_KEEP = ("csrc/src/", "csrc/include/", "LICENSE")


class DaqpSourceError(CrazyMpcError, RuntimeError):
    """DAQP's sdist could not be downloaded, or is not the pinned one."""


def daqp_dir(cache_dir: Path | None = None) -> Path:
    """The extracted sources (``src/``, ``include/``, ``LICENSE``), downloading them if needed.

    Raises:
        DaqpSourceError: the download failed or the sdist's SHA-256 is not the pinned one.
    """
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    dest = root / f"daqp-{DAQP_VERSION}-{DAQP_SDIST_SHA256[:12]}"
    if _valid(dest):
        return dest
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".daqp-", dir=root) as tmp:
        sdist = _download(Path(tmp))
        staged = Path(tmp) / "x"
        _extract(sdist, staged)
        shutil.rmtree(dest, ignore_errors=True)
        try:
            os.rename(staged, dest)
        except OSError:
            pass  # another process extracted it first
    if not _valid(dest):
        raise DaqpSourceError(f"DAQP's sources in {dest} do not match their manifest")
    return dest


def _download(folder: Path) -> Path:
    req = folder / "requirements.txt"
    req.write_text(f"daqp=={DAQP_VERSION} --hash=sha256:{DAQP_SDIST_SHA256}\n")
    cmd = [sys.executable, "-m", "pip", "download", "--no-binary", ":all:", "--no-deps",
           "--require-hashes", "-r", str(req), "-d", str(folder), "--quiet"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    found = list(folder.glob("daqp-*.tar.gz"))
    if proc.returncode != 0 or len(found) != 1:
        last = (proc.stderr or proc.stdout).strip().splitlines()
        raise DaqpSourceError(
            f"could not download daqp=={DAQP_VERSION}'s sdist from PyPI: {last[-1] if last else 'no file'}"
        )
    if _sha256(found[0]) != DAQP_SDIST_SHA256:  # pip checked it; checked again, on the file used
        raise DaqpSourceError(f"{found[0].name} is not the pinned sdist (SHA-256 {DAQP_SDIST_SHA256})")
    return found[0]


def _extract(sdist: Path, dest: Path) -> None:
    prefix = f"daqp-{DAQP_VERSION}/"
    manifest = {}
    with tarfile.open(sdist, "r:gz") as tar:
        for member in tar.getmembers():
            rel = member.name.removeprefix(prefix)
            if not member.isfile() or not rel.startswith(_KEEP) or not rel.endswith((".c", ".h", "LICENSE")):
                continue
            out = dest / rel.removeprefix("csrc/")
            out.parent.mkdir(parents=True, exist_ok=True)
            data = tar.extractfile(member).read()
            out.write_bytes(data)
            manifest[str(out.relative_to(dest))] = hashlib.sha256(data).hexdigest()
    (dest / "manifest.json").write_text(json.dumps({"sdist_sha256": DAQP_SDIST_SHA256, "files": manifest}, indent=1))


def _valid(dest: Path) -> bool:
    try:
        meta = json.loads((dest / "manifest.json").read_text())
        files = meta["files"]
        return (
            meta["sdist_sha256"] == DAQP_SDIST_SHA256
            and any(name.startswith("src/") for name in files)
            and all(_sha256(dest / name) == digest for name, digest in files.items())
        )
    except (OSError, ValueError, KeyError):
        return False


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def c_sources(folder: Path) -> list[Path]:
    """DAQP's C files (every ``src/*.c``)."""
    return sorted((folder / "src").glob("*.c"))
