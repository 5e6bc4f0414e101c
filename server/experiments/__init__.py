"""The paper's experiments (§5) on the virtual robot: point-to-point, tracking, frequency sweep."""

from server.experiments.conditions import Conditions, ModelSource, Setup, prepare
from server.experiments.identification import identify
from server.experiments.metrics import ErrorRow, error_row, slope
from server.experiments.output import (
    log_metadata,
    log_records,
    write_log,
    write_outputs,
)
from server.experiments.point_to_point import POINT_TO_POINT_LAWS, run_point_to_point
from server.experiments.result import ExperimentResult, Row
from server.experiments.sweep import SWEEP_LAWS, run_sweep
from server.experiments.tracking import (
    POINT_TO_POINT_ON_TRACKING,
    TRACKING_LAWS,
    run_tracking,
)
from server.experiments.tuning import Bandwidth, GainChoice, bandwidth, choose_gains

__all__ = [
    "Bandwidth",
    "Conditions",
    "ErrorRow",
    "ExperimentResult",
    "GainChoice",
    "ModelSource",
    "POINT_TO_POINT_LAWS",
    "POINT_TO_POINT_ON_TRACKING",
    "Row",
    "SWEEP_LAWS",
    "Setup",
    "TRACKING_LAWS",
    "bandwidth",
    "choose_gains",
    "error_row",
    "identify",
    "log_metadata",
    "log_records",
    "prepare",
    "run_point_to_point",
    "run_sweep",
    "run_tracking",
    "slope",
    "write_log",
    "write_outputs",
]
