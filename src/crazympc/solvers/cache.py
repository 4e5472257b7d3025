"""The one folder of generated and installed binaries: ``$CRAZYMPC_CACHE`` or ``~/.cache/crazympc``.

Both the compile cache (:mod:`crazympc.solvers.codegen`) and the installed HPIPM builds
(:mod:`crazympc.solvers.hpipm_lib`) live in it; this module is below both of them.
"""

from __future__ import annotations

import os
from pathlib import Path


def default_cache_dir() -> Path:
    """``$CRAZYMPC_CACHE`` when set, else ``~/.cache/crazympc`` (read at every call)."""
    env = os.environ.get("CRAZYMPC_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "crazympc"
