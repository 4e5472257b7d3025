"""``crazympc robustness``: Monte-Carlo trials of every controller on randomised, realistic plants.

One way through the package, each module importing only those above it in this list:

* :mod:`.trials`: the randomisation, the controllers, one trial (a pure function of its spec), the
  trial log;
* :mod:`.report`: the summary (``summary.csv``), box plots and the sweep's report;
* :mod:`.sweep`: :func:`run_sweep`, every trial on a local pool or a Dask cluster, then the reports
  (the sweep's, and the study's when the sweep is written into a study folder).
"""

from crazympc.experiments.robustness.report import summarise, write_robustness_report
from crazympc.experiments.robustness.sweep import Executor, run_sweep
from crazympc.experiments.robustness.trials import (
    CONTROLLERS,
    REPORT_TRIALS,
    ControllerSpec,
    TrialSpec,
    draw_trials,
    read_trials,
    run_trial,
)

__all__ = [
    "CONTROLLERS",
    "REPORT_TRIALS",
    "ControllerSpec",
    "Executor",
    "TrialSpec",
    "draw_trials",
    "read_trials",
    "run_sweep",
    "run_trial",
    "summarise",
    "write_robustness_report",
]
