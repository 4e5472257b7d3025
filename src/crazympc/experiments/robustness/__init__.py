"""``crazympc robustness``: Monte-Carlo trials of every controller on randomised, realistic plants.

One way through the package, each module importing only those above it in this list:

* :mod:`.trials`: the randomisation, the controllers, one trial (a pure function of its spec), the
  trial log;
* :mod:`.grid`: the grid of vehicles the shipped controller does not know (``--grid``), one grid
  trial, its criterion and report;
* :mod:`.report`: the summary (``summary.csv``), box plots and the sweep's report;
* :mod:`.sweep`: :func:`run_sweep` (and :func:`run_grid_sweep`), every trial on a local pool or a Dask
  cluster, then the reports (the sweep's, and the study's when the sweep is written into a study folder).
"""

from crazympc.experiments.robustness.grid import GRID_CONTROLLERS, grid_summary
from crazympc.experiments.robustness.report import summarise, write_robustness_report
from crazympc.experiments.robustness.sweep import Executor, run_grid_sweep, run_sweep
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
    "GRID_CONTROLLERS",
    "REPORT_TRIALS",
    "ControllerSpec",
    "Executor",
    "TrialSpec",
    "draw_trials",
    "grid_summary",
    "read_trials",
    "run_grid_sweep",
    "run_sweep",
    "run_trial",
    "summarise",
    "write_robustness_report",
]
