"""The package's exception hierarchy.

Every error a user can cause (a bad configuration value, an unknown parameter set, a malformed file)
is a :class:`ConfigError` whose message names the field, the bad value and what is allowed. Solver
trouble that the caller must handle is a :class:`SolverError`; radio trouble is a :class:`LinkError`.
"""

from __future__ import annotations


class CrazyMpcError(Exception):
    """Base class of every error raised on purpose by crazympc."""


class ConfigError(CrazyMpcError, ValueError):
    """A configuration value, parameter file or command-line option is invalid."""


class SolverError(CrazyMpcError, RuntimeError):
    """A solver could not be built or returned no usable solution."""


class LinkError(CrazyMpcError, RuntimeError):
    """The link to a (real or virtual) Crazyflie failed."""


def checked_replace(obj, what: str, **changes: object):
    """A copy of the frozen dataclass ``obj`` with ``changes`` (validated again by its constructor).

    Raises:
        ConfigError: a field ``obj`` does not have (naming ``what``, e.g. "pid option"), or an
            invalid value.
    """
    import dataclasses

    names = {f.name for f in dataclasses.fields(obj)}
    unknown = sorted(set(changes) - names)
    if unknown:
        raise ConfigError(f"unknown {what}(s) {unknown}; allowed: {sorted(names)}")
    return dataclasses.replace(obj, **changes)
