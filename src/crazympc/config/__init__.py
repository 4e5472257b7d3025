"""Run configuration: immutable, typed, validated, layered from presets, files and ``key=value``.

A run is one method (``dms`` or ``dc``) on one task. Its configuration is built in layers, later
ones winning:

1. the sections' defaults (:mod:`crazympc.config.sections`);
2. a preset (``paper``: the seed report's own settings, per method; ``fair``: both methods at
   N = 20, h = 0.05 s with the same weights, bounds and tolerance, hard bounds, IPOPT: the fair side
   of the comparison; ``default``: the command line's default for simulating and flying, the fair
   grid with soft constraints and the real-time iteration; ``authors``: the configuration behind
   the report's numbers, as its authors' code ran it, docs/model.md), a TOML file shipped in
   ``crazympc/data/configs``;
3. the task's own settings (:data:`TASKS`);
4. a user TOML file of the same form (``--config``);
5. ``--set section.key=value`` overrides (values in TOML syntax: ``--set transcription.N=40``,
   ``--set ocp.soft=true``, ``--set task.target=[0.2,0.2,0.6]``).

A preset or user file has sections ``[params] [ocp] [transcription] [solver] [plant] [task]
[prediction]``, and may nest the same sections under ``[dms]`` or ``[dc]`` to apply to one method
only. Each section is a dataclass whose fields are its keys (:mod:`crazympc.config.schema`); most
are the options dataclasses of the components they configure, so a new option of a component is a
new key. Unknown sections or keys, wrong types and invalid values raise :class:`ConfigError`
naming the key.
"""

from crazympc.config.load import DEFAULT_PRESET, DEFAULT_TASK, TASKS, load_config
from crazympc.config.sections import (
    Q_SEED_DC,
    Q_SEED_DMS,
    SECTIONS,
    Method,
    OcpSection,
    ParamsSection,
    PlantSection,
    Preset,
    RunConfig,
    SolverSection,
    TaskSection,
    TranscriptionSection,
)
from crazympc.errors import ConfigError

__all__ = [
    "DEFAULT_PRESET",
    "DEFAULT_TASK",
    "Q_SEED_DC",
    "Q_SEED_DMS",
    "SECTIONS",
    "TASKS",
    "ConfigError",
    "Method",
    "OcpSection",
    "ParamsSection",
    "PlantSection",
    "Preset",
    "RunConfig",
    "SolverSection",
    "TaskSection",
    "TranscriptionSection",
    "load_config",
]
