"""``crazympc study``: the seed report's experiments, measured here, and a fair comparison beside them.

One way through the package, each module importing only those above it in this list:

* :mod:`.plan`: the experiments (open loop, closed loop, interleaved speed-ups), the three plans
  (quick, default, full) that list them, the folder layout;
* :mod:`.progress`: one line per finished experiment with an ETA (off a terminal), or a bar;
* :mod:`.interleave`: the interleaved speed-up runs (the report's method and every backend at the
  same states, in turn);
* :mod:`.tables`: the records flattened into CSVs, and the report tables made from them;
* :mod:`.authors`: the ``authors`` configuration's table beside the report's figures, and the
  report's claims per configuration;
* :mod:`.figures`: the figures, from the CSVs;
* :mod:`.conclusions`: the conclusions, each sentence computed from the CSV rows;
* :mod:`.report`: the HTML and Markdown report (and a robustness sweep in ``DIR/robustness``);
* :mod:`.run`: :func:`run_study`, every experiment into a folder, resumable, then the report.

The study never imports :mod:`crazympc.experiments.robustness`; what they share is in
:mod:`crazympc.experiments.reporting`.
"""

from crazympc.experiments.study.plan import (
    BACKENDS,
    METHODS,
    REPORT_CLOSED_LOOP,
    REPORT_TABLE_II,
    ClosedLoopUnit,
    OpenLoopUnit,
    SpeedupUnit,
    StudyPlan,
    Unit,
    trajectories_dir,
    units_dir,
)
from crazympc.experiments.study.report import write_report
from crazympc.experiments.study.run import StudyOutcome, load_unit, run_study

__all__ = [
    "BACKENDS",
    "METHODS",
    "REPORT_CLOSED_LOOP",
    "REPORT_TABLE_II",
    "ClosedLoopUnit",
    "OpenLoopUnit",
    "SpeedupUnit",
    "StudyOutcome",
    "StudyPlan",
    "Unit",
    "load_unit",
    "run_study",
    "trajectories_dir",
    "units_dir",
    "write_report",
]
