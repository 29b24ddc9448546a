"""The myCobot's orientation angles ``rx, ry, rz`` and poses in the arm's units.

Convention
----------
The Elephant Robotics arms (myCobot 280 / 320, mechArm) report and take the orientation of the
flange as three angles ``rx, ry, rz`` (degrees) with

    R = Rz(rz) @ Ry(ry) @ Rx(rx)

i.e. roll ``rx`` about the fixed base X axis first, then pitch ``ry`` about the fixed Y, then
yaw ``rz`` about the fixed Z ("fixed-axis XYZ", extrinsic xyz); the same matrix read as moving
axes is Z-Y'-X'' (yaw, pitch, roll). Range: ``rx, rz`` in [-180, 180], ``ry`` in [-90, 90].

Sources:

1. Elephant Robotics, myCobot 320 user notes, "Drive Related" Q&A on
   ``send_coords([x, y, z, rx, ry, rz], speed, 1)`` (repository ``elephantrobotics/
   myCobot320-docs``, file ``3-UserNotes/320_PI/1_driver.md``): rx, ry and rz "correspond to
   rpy, that is roll, pitch and yaw", "the order of Euler angles is zyx", about the arm's own
   (moving) axes: Z-Y'-X'' = the fixed-axis product above.
2. The vendor's client, pymycobot 4.0.7, ``pymycobot/tool_coords.py``:
   ``CvtEulerAngleToRotationMatrix(coords[3:6])`` spells the matrix out element by element,
   ``R[2,0] = -sin ry``, ``R[2,1] = cos ry sin rx``, ``R[0,0] = cos rz cos ry`` ..., which is
   ``Rz(rz) Ry(ry) Rx(rx)``; ``flangeToTool`` applies it to the angles of ``get_coords()``.
   The same function appears in the vendor's dual-arm client (``cvt_euler_angle_to_rotation_
   matrix`` beside ``get_coords``).

Not verified on hardware (none was available); the round trip is pinned by the tests.

Gimbal lock (``ry = +-90 deg``): only ``rx - rz`` (or ``rx + rz``) is defined there. This module
takes ``rz`` from a ``reference`` (the previous sample of a stream; 0 without one) and computes
``rx`` consistently, so the angles always reproduce the matrix and never become NaN.
"""

from __future__ import annotations

import numpy as np

from . import so3

__all__ = ["rpy_to_matrix", "matrix_to_rpy", "pose_to_coords", "coords_to_pose", "LOCK_TOL"]

#: ``cos(ry)`` below which the yaw is taken from the reference (gimbal lock). At this size the
#: reconstruction error of that choice is below 1e-9 rad, far under the arm's 0.01 deg step.
LOCK_TOL = 1e-9


def rpy_to_matrix(angles):
    """``Rz(rz) Ry(ry) Rx(rx)`` of angles ``(rx, ry, rz)`` in radians.

    Parameters
    ----------
    angles : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    a = np.asarray(angles, dtype=float)
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"angles must have shape (..., 3), got {a.shape}")
    sx, sy, sz = np.sin(a[..., 0]), np.sin(a[..., 1]), np.sin(a[..., 2])
    cx, cy, cz = np.cos(a[..., 0]), np.cos(a[..., 1]), np.cos(a[..., 2])
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = cz * cy
    R[..., 0, 1] = cz * sy * sx - sz * cx
    R[..., 0, 2] = cz * sy * cx + sz * sx
    R[..., 1, 0] = sz * cy
    R[..., 1, 1] = sz * sy * sx + cz * cx
    R[..., 1, 2] = sz * sy * cx - cz * sx
    R[..., 2, 0] = -sy
    R[..., 2, 1] = cy * sx
    R[..., 2, 2] = cy * cx
    return R


def matrix_to_rpy(R, reference=None):
    """Angles ``(rx, ry, rz)`` (rad) with ``Rz(rz) Ry(ry) Rx(rx) = R``.

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)
        Rotation matrices (validated by :func:`motionctl.so3.check_matrices`).
    reference : array_like, shape (..., 3), optional
        Angles of a nearby rotation (the previous sample). Used only at gimbal lock, where its
        ``rz`` is kept; without it ``rz = 0`` there.

    Returns
    -------
    ndarray, shape (..., 3)
        ``rx, rz`` in [-pi, pi], ``ry`` in [-pi/2, pi/2].

    Notes
    -----
    ``rz`` from the first column, then ``rx`` from the rotation left after undoing ``Rz``
    (``Rz^T R = Ry Rx``, whose second row is ``(0, cos rx, -sin rx)``), so ``rx`` is consistent
    with whatever ``rz`` was chosen and the result reproduces ``R`` even at the lock.
    """
    R = so3.check_matrices(R, "R")
    r00, r10, r20 = R[..., 0, 0], R[..., 1, 0], R[..., 2, 0]
    cy = np.hypot(r00, r10)
    ry = np.arctan2(-r20, cy)
    rz = np.arctan2(r10, r00)
    locked = cy < LOCK_TOL
    if np.any(locked):
        ref_z = 0.0 if reference is None else np.broadcast_to(
            np.asarray(reference, dtype=float), R.shape[:-2] + (3,))[..., 2]
        rz = np.where(locked, ref_z, rz)
    c, s = np.cos(rz), np.sin(rz)
    rx = np.arctan2(s * R[..., 0, 2] - c * R[..., 1, 2], c * R[..., 1, 1] - s * R[..., 0, 1])
    return np.stack([rx, ry, rz], axis=-1)


def pose_to_coords(pose, reference=None):
    """Our pose ``[x, y, z (m), rotation vector (rad)]`` as the arm's ``[mm, mm, mm, deg x3]``.

    Parameters
    ----------
    pose : array_like, shape (..., 6)
    reference : array_like, shape (..., 6), optional
        The arm's coords of a nearby pose (mm, deg), for the gimbal-lock choice.

    Returns
    -------
    ndarray, shape (..., 6)
        Not rounded: the codec rounds to the device step.
    """
    pose = np.asarray(pose, dtype=float)
    if pose.ndim < 1 or pose.shape[-1] != 6:
        raise ValueError(f"pose must have shape (..., 6) [x, y, z, rx, ry, rz], got {pose.shape}")
    ref = None if reference is None else np.radians(np.asarray(reference, dtype=float)[..., 3:])
    rpy = matrix_to_rpy(so3.rotvec_to_matrix(pose[..., 3:]), ref)
    return np.concatenate([pose[..., :3] * 1000.0, np.degrees(rpy)], axis=-1)


def coords_to_pose(coords, previous=None):
    """The arm's ``[mm, mm, mm, rx, ry, rz deg]`` as our pose ``[m, rotation vector]``.

    Parameters
    ----------
    coords : array_like, shape (..., 6)
    previous : array_like, shape (..., 6), optional
        A previous pose of ours: the rotation vector is chosen continuous with it
        (:func:`motionctl.so3.continuous_rotvec`).

    Returns
    -------
    ndarray, shape (..., 6)
    """
    coords = np.asarray(coords, dtype=float)
    if coords.ndim < 1 or coords.shape[-1] != 6:
        raise ValueError(f"coords must have shape (..., 6) [x, y, z, rx, ry, rz], got {coords.shape}")
    v = so3.matrix_to_rotvec(rpy_to_matrix(np.radians(coords[..., 3:])))
    if previous is not None:
        v = so3.continuous_rotvec(v, np.asarray(previous, dtype=float)[..., 3:])
    return np.concatenate([coords[..., :3] / 1000.0, v], axis=-1)
