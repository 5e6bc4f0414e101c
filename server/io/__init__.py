"""Hardware interface (ros2_control lifecycle) and its backends, encoders and homing."""

from server.io.comedi import ComediHardware
from server.io.encoders import Encoders, counts_from_positions, unwrap_step
from server.io.hardware import HardwareInterface, Lifecycle, Status
from server.io.homing import Homeable, home_at_known_pose, parked_sliders

__all__ = [
    "ComediHardware",
    "Encoders",
    "HardwareInterface",
    "Homeable",
    "Lifecycle",
    "Status",
    "counts_from_positions",
    "home_at_known_pose",
    "parked_sliders",
    "unwrap_step",
]
