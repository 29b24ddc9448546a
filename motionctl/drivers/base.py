"""The one interface every robot driver implements.

A pose at this boundary is ``[x, y, z, rx, ry, rz]``: metres and a rotation vector (axis times
angle, radians) in the robot base frame, UR's convention. Drivers for arms that speak another
convention (the myCobot's Euler angles, mm) convert inside the driver.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..errors import RobotError

__all__ = ["Robot"]


class Robot(ABC):
    """A connected arm the control loop can stream to.

    Use as a context manager: ``with driver as robot: ...`` connects on entry and, on every
    exit path, stops the arm and closes the link.

    Attributes
    ----------
    rate_hz : float
        The control rate the arm wants (the loop samples the trajectory at this rate).
    capabilities : frozenset of str
        What the arm can do beyond streaming: ``"freedrive"`` (hand guiding for teaching),
        ``"move"`` (a blocking linear approach move).
    """

    rate_hz: float = 500.0
    capabilities: frozenset = frozenset()

    # -- link ---------------------------------------------------------------------------------
    @abstractmethod
    def connect(self) -> None:
        """Open the link. Raises ``RobotError`` naming what was tried when nothing answers."""

    @abstractmethod
    def close(self) -> None:
        """Close the link (idempotent). Does not move the arm."""

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        try:
            self.stop()
        except Exception:
            # Stopping a dead link cannot work; closing must still happen and the original
            # exception (if any) must propagate.
            pass
        finally:
            self.close()
        return False

    # -- state --------------------------------------------------------------------------------
    @abstractmethod
    def actual_pose(self) -> np.ndarray:
        """The measured TCP pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector in rad)."""

    # -- motion -------------------------------------------------------------------------------
    def start_streaming(self) -> None:
        """Prepare for a stream of :meth:`servo` calls (arm a watchdog, set fresh mode...)."""

    @abstractmethod
    def servo(self, pose) -> None:
        """Send one cycle's target pose ``[x, y, z, rx, ry, rz]``; returns without waiting.

        Raises ``SafetyError`` if the arm reports a protective / emergency stop and
        ``ConnectionLost`` if the link went away.
        """

    @abstractmethod
    def stop(self) -> None:
        """Controlled stop: end any stream or move and leave the arm at rest."""

    def move_to(self, pose, speed: float, acceleration: float) -> None:
        """Blocking linear move to ``pose`` (for "move to start"), if the arm can."""
        raise RobotError(f"{type(self).__name__} cannot make an approach move")

    def freedrive(self, enable: bool) -> None:
        """Enter (``True``) or leave (``False``) hand-guiding mode, if the arm can."""
        raise RobotError(f"{type(self).__name__} has no freedrive mode")
