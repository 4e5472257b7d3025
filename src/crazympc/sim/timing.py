"""Whole numbers of plant steps: the one check that a period is a multiple of the plant's step."""

from __future__ import annotations

from crazympc.errors import ConfigError


def steps_per_period(period: float, dt: float, what: str = "controller step") -> int:
    """Number of plant steps in one period, which must be an integer multiple of ``dt``.

    Raises:
        ConfigError: when ``period / dt`` is not (within 1e-9) a positive integer.
    """
    if not dt > 0:
        raise ConfigError(f"plant.dt must be positive, got {dt!r}")
    n = round(period / dt)
    if n < 1 or abs(n * dt - period) > 1e-9 * max(1.0, period):
        raise ConfigError(f"{what} {period!r} s must be an integer multiple of plant.dt = {dt!r} s")
    return n
