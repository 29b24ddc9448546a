"""A simulated Universal Robots controller for the real ``ur_rtde`` client.

:class:`URSimulator` (``sim.ur.server``) serves RTDE (30004), the dashboard (29999) and the
script interface (30003) on one loopback address; ``python -m sim ur`` runs one until
interrupted. Layers: :mod:`~sim.ur.rtde` (wire codec), :mod:`~sim.ur.dashboard` (text
commands), :mod:`~sim.ur.script` (the uploaded control script's behaviour),
:mod:`~sim.ur.arm` (motion and servo tracking), :mod:`~sim.ur.kinematics` (UR DH kinematics).
"""

from .server import URSimulator, ServoTarget, main

__all__ = ["URSimulator", "ServoTarget", "main"]
