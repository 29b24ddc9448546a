"""A simulated myCobot 280 serial device on a pseudo-terminal (``python -m sim mycobot``)."""

from .device import HOME, MyCobotDevice, main

__all__ = ["MyCobotDevice", "main", "HOME"]
