"""What ``crazympc mcu build`` builds: the grid, the precision and the run configuration.

The controller is the project's real-time iteration on multiple shooting, for a set-point task, with
the configuration of a preset (``default``: soft state bounds) and ``--set`` overrides like every
other command; ``N`` and ``h`` are the transcription's. The recorded sequence is a closed-loop run
of the ``rti`` backend, ``steps`` controller steps long, flown with the horizon ``fly_N`` (default:
the preset's own, N = 20 for ``default``), so that every N of a table is fed the same states (a
short horizon alone can leave the box: N = 5 does at step 30).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from crazympc.config import Method, Preset, RunConfig, load_config
from crazympc.errors import ConfigError
from crazympc.solvers.sqp_options import QpMethod

#: Set before the user's overrides: the MCU step runs the plain 13-state model (the ``default``
#: preset's offset-free, lag-aware prediction adds seven states), and its recorded sequence is flown
#: on the motors path at one step per h (the preset simulates the flight path at 50 Hz).
PLAIN_MODEL = (
    "prediction.offset_free=false",
    "prediction.motor_tau=none",
    "plant.command_path='motors'",
    "plant.motor_tau=0",
    "task.control_period=none",
)


class Precision(StrEnum):
    """The C code's floating-point type (``cmpc_real``): the Cortex-M4F's FPU is single precision;
    double runs in software there."""

    FLOAT32 = "float32"
    FLOAT64 = "float64"

    @property
    def c_type(self) -> str:
        return "float" if self is Precision.FLOAT32 else "double"

    @property
    def nbytes(self) -> int:
        return 4 if self is Precision.FLOAT32 else 8


#: The QP methods of an MCU build (:class:`~crazympc.solvers.sqp_options.QpMethod`): ``riccati``, the
#: project's stage-wise Riccati QP (``cmpc_qp_riccati.c`` and ``cmpc_riccati.c``, shared with the host);
#: ``daqp``, the states condensed out and the dense QP solved by DAQP (``mcu_qp_daqp.c``, DAQP's sources
#: from its PyPI sdist).
MCU_QP_METHODS = (QpMethod.RICCATI, QpMethod.DAQP)


def qp_sources(method: QpMethod) -> tuple[str, ...]:
    """The C files that implement ``cmpc_qp.h`` for ``method``."""
    return ("cmpc_qp_riccati.c", "cmpc_riccati.c") if method is QpMethod.RICCATI else ("mcu_qp_daqp.c",)


#: The compiler optimisation levels allowed for the firmware (``-O3``, the default, takes the fewest
#: instructions: docs/mcu.md).
OPT_LEVELS = ("-O3", "-O2", "-Os")

#: The horizon lengths accepted (the dense condensed QP grows as N^2 in RAM).
N_RANGE = (1, 60)


@dataclass(frozen=True)
class McuOptions:
    """One MCU build.

    Attributes:
        N: Horizon length (nodes 0..N).
        h: Interval length, s.
        precision: ``float32`` or ``float64``.
        preset: The configuration preset.
        overrides: ``section.key=value`` overrides (as ``--set``).
        steps: Controller steps of the recorded closed-loop run.
        opt: Compiler optimisation flag of the firmware.
        stack_bytes: The firmware's stack region (its peak use is measured).
        fly_N: Horizon of the controller that flies the recorded run (``None``: the preset's).
        qp: The QP solver.
    """

    N: int = 10
    h: float = 0.05
    precision: Precision = Precision.FLOAT32
    preset: Preset = Preset.DEFAULT
    overrides: tuple[str, ...] = ()
    steps: int = 100
    opt: str = "-O3"
    stack_bytes: int = 16384
    fly_N: int | None = None
    qp: QpMethod = QpMethod.RICCATI

    def __post_init__(self) -> None:
        if isinstance(self.N, bool) or not isinstance(self.N, int) or not N_RANGE[0] <= self.N <= N_RANGE[1]:
            raise ConfigError(f"mcu N must be an integer from {N_RANGE[0]} to {N_RANGE[1]}, got {self.N!r}")
        if (
            isinstance(self.h, bool)
            or not isinstance(self.h, (int, float))
            or not (math.isfinite(self.h) and self.h > 0)
        ):
            raise ConfigError(f"mcu h must be a positive number of seconds, got {self.h!r}")
        try:
            object.__setattr__(self, "precision", Precision(self.precision))
        except ValueError:
            allowed = [p.value for p in Precision]
            raise ConfigError(f"mcu precision must be one of {allowed}, got {self.precision!r}") from None
        try:
            object.__setattr__(self, "preset", Preset(self.preset))
        except ValueError:
            allowed = [p.value for p in Preset]
            raise ConfigError(f"mcu preset must be one of {allowed}, got {self.preset!r}") from None
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or not 3 <= self.steps <= 2000:
            raise ConfigError(f"mcu steps must be an integer from 3 to 2000, got {self.steps!r}")
        if self.opt not in OPT_LEVELS:
            raise ConfigError(f"mcu opt must be one of {list(OPT_LEVELS)}, got {self.opt!r}")
        if self.fly_N is not None and (not isinstance(self.fly_N, int) or not N_RANGE[0] <= self.fly_N <= N_RANGE[1]):
            raise ConfigError(f"mcu fly_N must be an integer from {N_RANGE[0]} to {N_RANGE[1]}, got {self.fly_N!r}")
        allowed = [q.value for q in MCU_QP_METHODS]
        if self.qp not in allowed:
            raise ConfigError(f"mcu qp must be one of {allowed}, got {self.qp!r}")
        object.__setattr__(self, "qp", QpMethod(self.qp))
        object.__setattr__(self, "overrides", tuple(self.overrides))

    def config(self, N: int | None = None) -> RunConfig:
        """The run configuration: the preset made plain (:data:`PLAIN_MODEL`), the overrides, then this
        grid (``N``: another horizon; 0: the preset's own), the ``rti`` backend and a closed loop that
        runs ``steps`` steps (no stop at the tolerance).

        Raises:
            ConfigError: a bad override, a path task, or a prediction model with extra states.
        """
        N = self.N if N is None else N
        fixed = [
            *([f"transcription.N={N}"] if N else []),
            f"transcription.h={float(self.h)!r}",
            'solver.backend="rti"',
            "task.stop_at_tolerance=false",
            f"task.max_time={self.steps * float(self.h)!r}",
        ]
        cfg = load_config(Method.DMS, "setpoint", self.preset, None, [*PLAIN_MODEL, *self.overrides, *fixed])
        if cfg.task.reference() is not None:
            raise ConfigError(f"crazympc mcu flies set-point tasks only; task.path = {cfg.task.path.value!r}")
        if cfg.prediction.active:
            raise ConfigError(
                "crazympc mcu runs the plain 13-state model: the [prediction] section must be inactive "
                "(no motor states, disturbance estimate or delay compensation)"
            )
        return cfg

    def fly_config(self) -> RunConfig:
        """The configuration that flies the recorded run: :meth:`config` with the horizon ``fly_N``."""
        return self.config(self.fly_N if self.fly_N is not None else 0)

    def label(self) -> str:
        """A short name: ``N10-h0.05-float32-default`` (and the flag when not ``-O3``: ``...-O2``; the
        QP solver when not ``riccati``: ``...-daqp``)."""
        opt = "" if self.opt == "-O3" else self.opt
        qp = "" if self.qp is QpMethod.RICCATI else f"-{self.qp.value}"
        return f"N{self.N}-h{self.h:g}-{self.precision.value}-{self.preset.value}{opt}{qp}"
