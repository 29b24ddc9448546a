"""motionctl: teach-and-play robot motion control with B-spline moving frames.

Key poses are interpolated (or approximated) by one 12-component B-spline on a shared knot
vector (origin and the three axis vectors: a *pseudo moving frame*, Jiang & Ma), each sample is
projected onto the nearest exact rotation by Newton steps on Euler parameters, checked against
safety limits, and streamed to the arm at its control rate.
"""

__version__ = "0.1.0"

from .errors import (  # noqa: F401
    ConnectionLost, EmergencyStop, MotionError, PlanningError, ProgramError, ProtectiveStop,
    RobotError, RotationError, SafetyError,
)
