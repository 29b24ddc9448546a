"""Rotations: conversions, and the nearest exact rotation to a pseudo frame.

Every function is vectorized over a leading batch axis: matrices have shape ``(..., 3, 3)``,
quaternions ``(..., 4)`` and rotation vectors ``(..., 3)``. Quaternions are always in the order
**(w, x, y, z)** (scalar first; scipy uses (x, y, z, w)). A rotation vector is axis times angle
in radians, UR's ``rx, ry, rz``.

The centre piece is :func:`nearest_rotation`, the paper's projection of a pseudo moving frame
``B`` on the nearest rotation ``C`` in the Frobenius norm (Jiang & Ma, eq. 11), solved by the
paper's Newton steps on Euler parameters (eq. 10, 14-16, a1-a8) made exact and global as in
``method.md`` §5: start from a pivoted quaternion of ``B`` (Shepperd) or a given reference
``R0``, take the Newton steps on ``R0^T B`` from ``d = 0`` where nothing is singular, certify
the answer (converged, and the Hessian definite: the objective is a Rayleigh quotient, whose
only local maximum is the global one), and fall back to the SVD for the rare uncertified case.
:class:`Projector` is the same computation for ONE matrix per call in plain Python floats,
warm-started from the previous answer, for the streaming loop. :func:`paper_newton` is the
paper's recipe exactly as printed, kept for reference.

References
----------
Jiang & Ma, "A new method to interpolate and approximate moving frames of a moving object"
(the seed paper). Shepperd, "Quaternion from rotation matrix", J. Guidance and Control 1(3),
1978. Horn, "Closed-form solution of absolute orientation using unit quaternions", JOSA A 4,
1987 (the 4x4 matrix ``K`` below; Davenport's q-method for Wahba's problem).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import RotationError

__all__ = [
    "quat_to_matrix", "matrix_to_quat", "rotvec_to_matrix", "matrix_to_rotvec",
    "quat_to_rotvec", "rotvec_to_quat", "quat_multiply", "continuous_rotvec",
    "rotation_angle", "angle_between", "geodesic", "nearest_rotation", "paper_newton",
    "Projector", "check_matrices", "quat_of_rotvec", "rotvec_of_quat", "quat_angle",
]

_TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _index(flat_i, shape):
    """A flat batch index as the tuple a user would type (``()`` for a single matrix)."""
    return tuple(int(i) for i in np.unravel_index(flat_i, shape)) if shape else ()


def check_matrices(B, name="B", require_positive_det=True):
    """Validate a batch of 3x3 matrices; return it as a float array.

    Parameters
    ----------
    B : array_like, shape (..., 3, 3)
    name : str
        How the message calls the input.
    require_positive_det : bool
        Refuse ``det(B) <= 0``: a reflection (or a singular matrix) has no nearest proper
        rotation that is worth trusting, and cannot come from valid key poses.

    Raises
    ------
    RotationError
        Wrong shape, a NaN / inf entry, or ``det <= 0``; the message gives the batch index.
    """
    B = np.asarray(B, dtype=float)
    if B.ndim < 2 or B.shape[-2:] != (3, 3):
        raise RotationError(f"{name} must have shape (..., 3, 3), got {B.shape}")
    batch = B.shape[:-2]
    if not np.isfinite(B).all():       # the per-matrix reduction only to name the culprit
        bad = ~np.isfinite(B).all(axis=(-2, -1))
        i = _index(np.flatnonzero(bad)[0], batch)
        raise RotationError(f"{name}{list(i) if i else ''} has a NaN or infinite entry"
                            f" ({int(bad.sum())} such matri{'x' if bad.sum() == 1 else 'ces'})")
    if require_positive_det:
        det = _det9(np.moveaxis(B.reshape(batch + (9,)), -1, 0)).reshape(-1)
        bad = ~(det > 0)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise _det_error(name, _index(j, batch), det[j])
    return B


def _det_error(name, i, det, scaled=False):
    return RotationError(
        f"{name}{list(i) if i else ''} has det{' (at unit scale)' if scaled else ''} = {det:.6g}"
        " <= 0: a reflection or singular"
        " matrix has no nearest proper rotation (are the key poses right-handed and close"
        " enough together?)")


def _check_last(x, n, name):
    x = np.asarray(x, dtype=float)
    if x.ndim < 1 or x.shape[-1] != n:
        raise RotationError(f"{name} must have shape (..., {n}), got {x.shape}")
    if not np.isfinite(x).all():
        j = np.flatnonzero(~np.isfinite(x).all(axis=-1))[0]
        i = _index(j, x.shape[:-1])
        raise RotationError(f"{name}{list(i) if i else ''} has a NaN or infinite entry")
    return x


# --------------------------------------------------------------------------------------------
# conversions
# --------------------------------------------------------------------------------------------
def quat_to_matrix(q):
    """Rotation matrix of a quaternion (w, x, y, z), normalized first (paper eq. 9).

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Quaternions (w, x, y, z); need not be unit, must not be zero.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    q = _check_last(q, 4, "q")
    n2 = np.einsum("...i,...i->...", q, q)
    if np.any(n2 == 0):
        raise RotationError("q has a zero quaternion")
    w, x, y, z = np.moveaxis(q, -1, 0)
    s = 2.0 / n2
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - s * (y * y + z * z)
    R[..., 0, 1] = s * (x * y - w * z)
    R[..., 0, 2] = s * (x * z + w * y)
    R[..., 1, 0] = s * (x * y + w * z)
    R[..., 1, 1] = 1 - s * (x * x + z * z)
    R[..., 1, 2] = s * (y * z - w * x)
    R[..., 2, 0] = s * (x * z - w * y)
    R[..., 2, 1] = s * (y * z + w * x)
    R[..., 2, 2] = 1 - s * (x * x + y * y)
    return R


def _shepperd(b):
    """Pivoted (Shepperd) quaternion (w, x, y, z) of matrices given as 9 row-major arrays.

    Reads the column of ``K + I`` (Horn's matrix, see :func:`_local_horn`) with the largest diagonal
    entry, so the divisor is never below 1/2 of the largest: exact for rotations at any angle,
    180 degrees included, and a good start for a near-rotation. Normalized; the sign is
    arbitrary (see :func:`_positive`). Returns 4 arrays (w, x, y, z).
    """
    b11, b12, b13, b21, b22, b23, b31, b32, b33 = b
    t = b11 + b22 + b33
    # K + I is symmetric: its columns share the off-diagonal entries x..w
    D0, D1, D2, D3 = 1 + t, 1 + 2 * b11 - t, 1 + 2 * b22 - t, 1 + 2 * b33 - t
    x, y, z = b32 - b23, b13 - b31, b21 - b12
    u, v, w = b12 + b21, b13 + b31, b23 + b32
    # pivot = argmax(D0..D3) as a tournament, the column chosen by 0/1 weights: np.where on
    # random masks costs several times an arithmetic pass
    a01, a23 = D0 >= D1, D2 >= D3
    top = np.maximum(D0, D1) >= np.maximum(D2, D3)
    m0, m1 = (top & a01).astype(float), (top & ~a01).astype(float)
    m2, m3 = (~top & a23).astype(float), (~top & ~a23).astype(float)
    q = (m0 * D0 + m1 * x + m2 * y + m3 * z, m0 * x + m1 * D1 + m2 * u + m3 * v,
         m0 * y + m1 * u + m2 * D2 + m3 * w, m0 * z + m1 * v + m2 * w + m3 * D3)
    inv = 1.0 / np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return tuple(c * inv for c in q)


def _positive(q):
    """The sign of quaternions (4 arrays) with w >= 0, stacked on the first axis."""
    q = np.stack(q)
    return q * np.where(q[0] < 0, -1.0, 1.0)


def matrix_to_quat(R):
    """Unit quaternion (w, x, y, z), w >= 0, of rotation matrices (Shepperd's method).

    Exact at every angle, 0 and 180 degrees included (no arccos of the trace). For a matrix
    that is not exactly orthogonal this is the pivoted estimate, not the nearest rotation: use
    :func:`nearest_rotation` for that.

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    R = check_matrices(R, "R")
    b = np.moveaxis(R.reshape(R.shape[:-2] + (9,)), -1, 0)
    return np.moveaxis(_positive(_shepperd(b)), 0, -1)


def quat_to_rotvec(q):
    """Rotation vector (axis times angle, rad) of quaternions (w, x, y, z); angle in [0, pi].

    Uses ``angle = 2 atan2(|v|, |w|)``, accurate at 0 and at 180 degrees alike.
    """
    q = _check_last(q, 4, "q")
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    w = q[..., 0]
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(n, w)
    # angle / n -> 2 / w as n -> 0 (relative error n^2 / 3, far below eps for n < 1e-8)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(n > 1e-8, angle / np.where(n > 1e-8, n, 1.0), 2.0 / np.where(w > 0, w, 1.0))
    return v * scale[..., None]


def rotvec_to_quat(v):
    """Unit quaternion (w, x, y, z) of rotation vectors (axis times angle, rad)."""
    v = _check_last(v, 3, "rotvec")
    theta = np.linalg.norm(v, axis=-1)
    half = 0.5 * theta
    # sin(theta/2)/theta with its series below 1e-4 (error ~ theta^4/3840 < eps)
    k = np.where(theta > 1e-4, np.sin(half) / np.where(theta > 1e-4, theta, 1.0), 0.5 - theta * theta / 48.0)
    return np.concatenate([np.cos(half)[..., None], v * k[..., None]], axis=-1)


def rotvec_to_matrix(v):
    """Rotation matrices of rotation vectors (axis times angle, rad)."""
    return quat_to_matrix(rotvec_to_quat(v))


def matrix_to_rotvec(R):
    """Rotation vectors (angle in [0, pi]) of rotation matrices, exact near 0 and 180 degrees."""
    return quat_to_rotvec(matrix_to_quat(R))


def quat_multiply(p, q):
    """Hamilton product ``p * q`` of quaternions (w, x, y, z) (rotation ``p`` after ``q``)."""
    p = _check_last(p, 4, "p")
    q = _check_last(q, 4, "q")
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def continuous_rotvec(v, previous):
    """Among the rotation vectors equivalent to ``v``, the one nearest ``previous``.

    ``v = theta * u`` describes the same rotation as ``(theta + 2 pi k) u`` for every integer
    ``k``; near 180 degrees consecutive samples of a stream may flip between ``pi u`` and
    ``-pi u``. Picking ``k`` nearest to ``previous`` keeps logs, plots and UR targets free of
    jumps.

    Parameters
    ----------
    v, previous : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    v = _check_last(v, 3, "rotvec")
    p = _check_last(previous, 3, "previous")
    v, p = np.broadcast_arrays(v, p)
    theta = np.linalg.norm(v, axis=-1)
    pn = np.linalg.norm(p, axis=-1)
    small = theta < 1e-12
    # the identity's axis is free: take the previous vector's own direction
    safe_theta = np.where(small, 1.0, theta)
    u = np.where(small[..., None], p / np.where(pn > 0, pn, 1.0)[..., None], v / safe_theta[..., None])
    theta = np.where(small, 0.0, theta)
    k = np.round((np.einsum("...i,...i->...", p, u) - theta) / _TWO_PI)
    return (theta + _TWO_PI * k)[..., None] * u


def rotation_angle(R):
    """Rotation angle in [0, pi] of rotation matrices (from the quaternion, not the trace)."""
    q = matrix_to_quat(R)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def angle_between(R1, R2):
    """Geodesic distance (rad, in [0, pi]) between rotations ``R1`` and ``R2``."""
    R1 = np.asarray(R1, dtype=float)
    R2 = np.asarray(R2, dtype=float)
    return rotation_angle(np.swapaxes(R1, -1, -2) @ R2)


def geodesic(R0, R1, s):
    """The rotation a fraction ``s`` of the way from ``R0`` to ``R1`` on the shortest arc.

    ``R0 exp(s log(R0^T R1))``. ``s`` broadcasts against the batch shape.
    """
    R0 = check_matrices(R0, "R0")
    R1 = check_matrices(R1, "R1")
    s = np.asarray(s, dtype=float)
    rel = matrix_to_rotvec(np.swapaxes(R0, -1, -2) @ R1)
    return R0 @ rotvec_to_matrix(rel * s[..., None])


# --------------------------------------------------------------------------------------------
# one rotation in plain floats (drivers, simulators, checks inside the control cycle)
# --------------------------------------------------------------------------------------------
def quat_of_rotvec(rx, ry, rz):
    """Unit quaternion ``(w, x, y, z)`` of one rotation vector (rad), in plain floats."""
    th = math.sqrt(rx * rx + ry * ry + rz * rz)
    if th < 1e-8:
        n = 1.0 / math.sqrt(1.0 + 0.25 * th * th)
        return n, 0.5 * rx * n, 0.5 * ry * n, 0.5 * rz * n
    s = math.sin(0.5 * th) / th
    return math.cos(0.5 * th), s * rx, s * ry, s * rz


def rotvec_of_quat(w, x, y, z):
    """Rotation vector (angle in [0, pi]) of one unit quaternion ``(w, x, y, z)``, plain floats."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    k = 2.0 * math.atan2(n, w) / n
    return k * x, k * y, k * z


def quat_angle(q1, q2):
    """Geodesic angle (rad, [0, pi]) between the rotations of two unit quaternions (w, x, y, z);
    from the relative quaternion's parts (atan2), accurate near 0 and pi alike."""
    a0, a1, a2, a3 = q1
    b0, b1, b2, b3 = q2
    w = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
    x = a0 * b1 - a1 * b0 - a2 * b3 + a3 * b2
    y = a0 * b2 + a1 * b3 - a2 * b0 - a3 * b1
    z = a0 * b3 - a1 * b2 + a2 * b1 - a3 * b0
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


# --------------------------------------------------------------------------------------------
# nearest rotation: the arithmetic, shared by the batch path (numpy arrays, one per matrix
# entry: structure of arrays) and the scalar path (Python floats). Only + - * / appear, so the
# same lines serve both.
# --------------------------------------------------------------------------------------------
def _det9(b):
    """Determinant of matrices given as 9 row-major entries."""
    b11, b12, b13, b21, b22, b23, b31, b32, b33 = b
    return b11 * (b22 * b33 - b23 * b32) - b12 * (b21 * b33 - b23 * b31) + b13 * (b21 * b32 - b22 * b31)


def _quat_rows(q):
    """Rotation matrix entries (9, row-major) of UNIT quaternions (w, x, y, z) (paper eq. 9)."""
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return (1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy))


def _horn(l):
    """Horn's matrix ``K`` of ``L`` (9 row-major entries), its 10 distinct entries.

    ``tr(C(q)^T L) = q^T K q`` for unit q (w, x, y, z), ``K = [[t, k^T], [k, L + L^T - t I]]``,
    ``t = tr L``, ``k = (L32 - L23, L13 - L31, L21 - L12)``. With ``q = (1, d) / sqrt(s)``,
    ``s = 1 + |d|^2`` (eq. 9-10), the paper's ``tr(s C L^T)`` is ``n(d) = t + 2 k.d + d^T Kd d``.

    Returns ``(t, k1, k2, k3, K11, K22, K33, K12, K13, K23)``.
    """
    l11, l12, l13, l21, l22, l23, l31, l32, l33 = l
    t = l11 + l22 + l33
    return (t, l32 - l23, l13 - l31, l21 - l12,
            2 * l11 - t, 2 * l22 - t, 2 * l33 - t, l12 + l21, l13 + l31, l23 + l32)


def _local_horn(r, b):
    """Horn's ``K`` (see :func:`_horn`) of ``L = R0^T B`` (``r``, ``b``: 9 row-major entries)."""
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = r
    b11, b12, b13, b21, b22, b23, b31, b32, b33 = b
    return _horn((r11 * b11 + r21 * b21 + r31 * b31, r11 * b12 + r21 * b22 + r31 * b32,
                  r11 * b13 + r21 * b23 + r31 * b33, r12 * b11 + r22 * b21 + r32 * b31,
                  r12 * b12 + r22 * b22 + r32 * b32, r12 * b13 + r22 * b23 + r32 * b33,
                  r13 * b11 + r23 * b21 + r33 * b31, r13 * b12 + r23 * b22 + r33 * b32,
                  r13 * b13 + r23 * b23 + r33 * b33))


def _newton_solve(K, d=None):
    """The Newton step on the paper's equations (a2): solve ``(f I - Kd) d = k``.

    With ``C_j = d_j s C - s D_j`` (a1) one has ``tr(s C B^T) = n(d)`` and
    ``tr(D_j B^T) = h_j = (k + Kd d)_j``, so the residuals are ``G = s (f d - h)``,
    ``f = n / s``, and the Jacobian (a5)-(a8) is ``s (f I - Kd) + O(|grad f|)``: at ``d = 0``
    exactly, and everywhere up to a term that vanishes at the solution (checked against the
    printed partial derivatives in the tests). Taking the step with ``s (f I - Kd)`` keeps
    Newton's quadratic convergence, makes every step one symmetric 3x3 solve (Cramer), and
    the new iterate comes out directly: ``d+ = d - (f I - Kd)^-1 (f d - k - Kd d)
    = (f I - Kd)^-1 k``.

    ``f = tr(C B^T)`` at ``d`` is the Rayleigh quotient ``(1, d)^T K (1, d) / (1 + |d|^2)``;
    ``d = None`` means ``d = 0`` (``f = t``).

    Returns ``d+`` and the leading minors ``(m1, m2, m3)`` of ``f I - Kd``: all positive iff
    the Hessian of ``tr(C B^T)`` at a stationary point, ``(2/s)(Kd - f I)``, is negative
    definite, i.e. the point is a strict local, hence the global, maximum of the Rayleigh
    quotient (Sylvester's criterion): the certificate.
    """
    t, k1, k2, k3, K11, K22, K33, K12, K13, K23 = K
    if d is None:
        f = t
    else:
        d1, d2, d3 = d
        f = ((t + 2 * (k1 * d1 + k2 * d2 + k3 * d3) + K11 * d1 * d1 + K22 * d2 * d2 + K33 * d3 * d3
              + 2 * (K12 * d1 * d2 + K13 * d1 * d3 + K23 * d2 * d3)) / (1 + d1 * d1 + d2 * d2 + d3 * d3))
    a, e, i = f - K11, f - K22, f - K33
    A = e * i - K23 * K23
    Bc = K13 * K23 + K12 * i
    Cc = K12 * K23 + e * K13
    E = a * i - K13 * K13
    F = K12 * K13 + a * K23
    I = a * e - K12 * K12
    det = a * A - K12 * Bc - K13 * Cc
    # adjugate of the symmetric [[a, -K12, -K13], [-K12, e, -K23], [-K13, -K23, i]]
    return ((A * k1 + Bc * k2 + Cc * k3) / det,
            (Bc * k1 + E * k2 + F * k3) / det,
            (Cc * k1 + F * k2 + I * k3) / det), (a, I, det)


def _compose(q0, d):
    """``q0 * (1, d1, d2, d3)``, unnormalized (``C = R0 C(d)``, eq. 10, as quaternions)."""
    w0, x0, y0, z0 = q0
    d1, d2, d3 = d
    return (w0 - x0 * d1 - y0 * d2 - z0 * d3,
            w0 * d1 + x0 + y0 * d3 - z0 * d2,
            w0 * d2 - x0 * d3 + y0 + z0 * d1,
            w0 * d3 + x0 * d2 - y0 * d1 + z0)


_STEP_TOL = 1e-8     # a Newton step this small leaves an error ~1e-16 (quadratic convergence)
_MARGIN = 1e-6       # definiteness margin, relative to 1 + |tr L|
# det(B) outside this range: B is far from unit scale (or far from a rotation). The nearest
# rotation of s B (s > 0) is that of B, so such matrices are first brought to a rotation's
# Frobenius norm sqrt(3): det(1e-150 R) underflows to 0 and det(1e200 R) overflows, and the
# margins and Shepperd's pivot (the "1 +" of K + I) assume unit scale. A planned pseudo frame
# has det >= 0.9 (planner.MIN_DET): the streaming loop never pays for this.
_DET_LO, _DET_HI = 0.5, 2.0


def _unit_scale(b):
    """Matrices as 9 row-major arrays, each scaled to Frobenius norm sqrt(3) (zero ones kept)."""
    m = np.abs(b).max(axis=0)
    b = b / np.where(m > 0, m, 1.0)            # first to max |entry| 1: the squares cannot overflow
    n = np.sqrt(np.einsum("ij,ij->j", b, b) / 3.0)
    return b / np.where(n > 0, n, 1.0)


def _unit_scale9(B):
    """One matrix (9 floats) scaled to Frobenius norm sqrt(3); unchanged if zero or non-finite."""
    if not all(math.isfinite(x) for x in B):
        return B
    m = max(abs(x) for x in B)
    if m == 0.0:
        return B
    B = tuple(x / m for x in B)
    n = math.sqrt(sum(x * x for x in B) / 3.0)
    return tuple(x / n for x in B)


# --------------------------------------------------------------------------------------------
# nearest rotation: batch path
# --------------------------------------------------------------------------------------------
def _svd_nearest(B):
    """Reference answer by the SVD: ``U diag(1, 1, det(U V^T)) V^T``."""
    U, _, Vt = np.linalg.svd(B)
    D = np.ones(B.shape[:-2] + (3,))
    D[..., 2] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[..., None, :]) @ Vt


_CHUNK = 16384


def _nearest_chunk(b, R0, max_steps):
    """Certified Newton answers for a slice (9 row-major arrays): unit quaternions (4 arrays),
    the certificate mask, and the number of steps."""
    q0 = _shepperd(b if R0 is None else np.ascontiguousarray(R0.reshape(-1, 9).T))
    K = _local_horn(_quat_rows(q0), b)
    d, minors = _newton_solve(K)          # the first step, from d = 0
    step = np.abs(d[0]) + np.abs(d[1]) + np.abs(d[2])
    steps = 1
    while steps < max_steps and (step > _STEP_TOL).any():
        dn, minors = _newton_solve(K, d)
        step = np.abs(dn[0] - d[0]) + np.abs(dn[1] - d[1]) + np.abs(dn[2] - d[2])
        d = dn
        steps += 1
    m1, m2, m3 = minors
    mg = _MARGIN * (np.abs(K[0]) + 1.0)
    ok = (step <= _STEP_TOL) & (m1 > mg) & (m2 > mg * mg) & (m3 > mg * mg * mg)
    q = _compose(q0, d)
    inv = 1.0 / np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return tuple(c * inv for c in q), ok, steps


def nearest_rotation(B, reference=None, *, max_steps=8, return_info=False):
    """The rotation ``C`` in SO(3) nearest ``B`` in the Frobenius norm (paper eq. 11).

    Minimizes ``||C - B||^2 = 3 - 2 tr(C B^T) + tr(B B^T)`` (eq. 12) over Euler parameters
    ``d = (c1, c2, c3) / c0`` (eq. 10) by Newton's method on the stationarity conditions
    (eq. 14-16, a2, a5-a8), made global as in ``method.md`` §5:

    1. a reference rotation ``R0`` near ``B``: the pivoted (Shepperd) quaternion of ``B``, or
       ``reference`` if given (e.g. the previous sample's answer);
    2. the Newton steps on ``R0^T B`` from ``d = 0``, where ``d`` stays small and nothing is
       singular, until every step is below 1e-8 (the error after it is then ~1e-16:
       quadratic convergence) or ``max_steps``;
    3. ``C = R0 C(d)``, composed as quaternions and normalized.

    Each answer is certified: converged, and the local Hessian negative definite.
    ``tr(C B^T)`` is a Rayleigh quotient of Horn's matrix ``K`` on the unit quaternions, whose
    only local maximum is the global one, so a certified answer is the global optimum.
    Uncertified entries (none seen for det(B) > 0 with a clear minimum singular value) are
    recomputed by the SVD.

    Parameters
    ----------
    B : array_like, shape (..., 3, 3)
        Pseudo frames (columns ex, ey, ez), ``det(B) > 0``.
    reference : array_like, shape (..., 3, 3) or (3, 3), optional
        Rotations near the answers to start from.
    max_steps : int
        Newton steps at most.
    return_info : bool
        Also return a dict: ``steps`` taken, ``fallback`` (count of SVD fallbacks).

    Returns
    -------
    C : ndarray, shape (..., 3, 3)
    info : dict, only if ``return_info``

    Raises
    ------
    RotationError
        Wrong shape, NaN / inf, or ``det(B) <= 0`` (with the batch index).

    See Also
    --------
    Projector : the same for one matrix per call, warm-started, for the streaming loop.
    paper_newton : the paper's recipe exactly as printed.
    """
    B = check_matrices(B, require_positive_det=False)
    shape = B.shape
    flat = B.reshape(-1, 3, 3)
    if reference is not None:
        R0 = check_matrices(reference, "reference")
        try:
            R0 = np.broadcast_to(R0, shape).reshape(-1, 3, 3)
        except ValueError:
            raise RotationError(f"reference of shape {R0.shape} does not broadcast to B's shape "
                                f"{shape}") from None
    C = np.empty_like(flat)
    steps = nbad = 0
    # Work in slices whose ~60 temporaries stay in cache: about 1.7x faster than one pass.
    for i in range(0, len(flat), _CHUNK):
        sl = slice(i, i + _CHUNK)
        b = np.ascontiguousarray(flat[sl].reshape(-1, 9).T)
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            det0 = det = _det9(b)
        if not ((det > _DET_LO) & (det < _DET_HI)).all():
            b = _unit_scale(b)
            det = _det9(b)
        if not (det > 0).all():
            j = int(np.flatnonzero(~(det > 0))[0])
            d0 = det0[j]          # as given, unless it under- or overflowed
            raise _det_error("B", _index(i + j, shape[:-2]), d0 if np.isfinite(d0) and d0 != 0 else det[j],
                             scaled=not (np.isfinite(d0) and d0 != 0))
        q, ok, n = _nearest_chunk(b, None if reference is None else R0[sl], max_steps)
        out = C[sl]
        for e, r in enumerate(_quat_rows(q)):
            out[:, e // 3, e % 3] = r
        bad = ~ok
        if bad.any():
            nbad += int(bad.sum())
            out[bad] = _svd_nearest(flat[sl][bad])
        steps = max(steps, n)
    C = C.reshape(shape)
    if return_info:
        return C, {"steps": steps, "fallback": nbad}
    return C


# --------------------------------------------------------------------------------------------
# nearest rotation: the paper's recipe exactly as printed
# --------------------------------------------------------------------------------------------
def _paper_D(d):
    d1, d2, d3 = d
    D1 = np.array([[d1, d2, d3], [d2, -d1, -1], [d3, 1, -d1]])
    D2 = np.array([[-d2, d1, 1], [d1, d2, d3], [-1, d3, -d2]])
    D3 = np.array([[-d3, -1, d1], [1, -d3, d2], [d1, d2, d3]])
    return D1, D2, D3


def _paper_C(d):
    """Eq. (10): C as a function of d = (c1, c2, c3) / c0."""
    d1, d2, d3 = d
    s = 1 + d1 * d1 + d2 * d2 + d3 * d3
    return np.array([
        [1 + d1 * d1 - d2 * d2 - d3 * d3, 2 * (d1 * d2 - d3), 2 * (d1 * d3 + d2)],
        [2 * (d1 * d2 + d3), 1 - d1 * d1 + d2 * d2 - d3 * d3, 2 * (d2 * d3 - d1)],
        [2 * (d1 * d3 - d2), 2 * (d2 * d3 + d1), 1 - d1 * d1 - d2 * d2 + d3 * d3],
    ]) / s


def paper_equations(d, B):
    """The paper's (a2) residuals and the Jacobian of (a5) built from (a6)-(a8), as printed.

    Returns ``G (3,)`` and ``J (3, 3)`` with ``J[j, i] = tr(dC_j/dd_i B^T)``.
    """
    d = np.asarray(d, dtype=float)
    B = np.asarray(B, dtype=float)
    s = 1 + d @ d
    C = _paper_C(d)
    D = _paper_D(d)
    E = [np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    S = {(0, 1): np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]], float),
         (0, 2): np.array([[0, 0, 1], [0, 0, 0], [1, 0, 0]], float),
         (1, 2): np.array([[0, 0, 0], [0, 0, 1], [0, 1, 0]], float)}
    G = np.array([np.trace((d[j] * s * C - s * D[j]) @ B.T) for j in range(3)])
    J = np.empty((3, 3))
    for j in range(3):
        for i in range(3):
            if i == j:
                dC = s * (C - E[j])                                     # (a6)-(a8), diagonal
            else:
                # As printed in (a7)-(a8) for dC3/dd1 the constant matrix has a single 1 at
                # (3, 1); the derivative of D_3 by d_1 is symmetric, as for every other pair.
                dC = 2 * d[j] * D[i] - 2 * d[i] * D[j] - s * S[tuple(sorted((i, j)))]
            J[j, i] = np.trace(dC @ B.T)
    return G, J


def paper_newton(B, steps=5):
    """The paper's recipe, exactly as printed: start (a3)-(a4), Newton steps (a5)-(a8).

    Kept for reference and tests; it fails for most orientations (``method.md`` §5: about
    23% success): (a4) takes square roots of absolute values and loses the signs of ``d``, and
    ``d = tan(theta/2) axis`` blows up as the angle nears 180 degrees. Use
    :func:`nearest_rotation`.

    Parameters
    ----------
    B : array_like, shape (3, 3)
    steps : int

    Returns
    -------
    ndarray, shape (3, 3)
        ``C(d)`` after the steps (NaN if the start is undefined: ``1 + tr B <= 0``).
    """
    B = np.asarray(B, dtype=float)
    with np.errstate(all="ignore"):
        Dv = 4.0 / (1 + np.trace(B))                                          # (a3)
        d = np.sqrt(np.abs(np.diag(B) * Dv + Dv - 2) / 2)                    # (a4)
        for _ in range(steps):
            G, J = paper_equations(d, B)
            try:
                d = d - np.linalg.solve(J, G)                                 # (a5)
            except np.linalg.LinAlgError:
                return np.full((3, 3), np.nan)
        return _paper_C(d)


# --------------------------------------------------------------------------------------------
# nearest rotation: one matrix per call, warm-started (the streaming loop)
# --------------------------------------------------------------------------------------------
# Chart p of the unit quaternions: q = (1, d) / sqrt(s) with the 1 at component p, i.e.
# d = (q_i / q_p for i != p), the paper's Euler-parameter ratios (eq. 10) for p = 0 and its
# "other cases, similar formulas" for p = 1, 2, 3. Each chart is regular where |q_p| is not
# small; the projector keeps the chart of the largest component, with hysteresis.
_CHART = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))


def _chart_horn(b, p):
    """Horn's ``K`` of ``B`` (9 row-major floats, see :func:`_horn`) with its rows and columns
    in chart ``p``'s order ``(p, others)``: ``(t, k1, k2, k3, K11, K22, K33, K12, K13, K23)``."""
    b11, b12, b13, b21, b22, b23, b31, b32, b33 = b
    t = b11 + b22 + b33
    x, y, z = b32 - b23, b13 - b31, b21 - b12
    u, v, w = b12 + b21, b13 + b31, b23 + b32
    if p == 0:
        return t, x, y, z, 2 * b11 - t, 2 * b22 - t, 2 * b33 - t, u, v, w
    if p == 1:
        return 2 * b11 - t, x, u, v, t, 2 * b22 - t, 2 * b33 - t, y, z, w
    if p == 2:
        return 2 * b22 - t, y, u, w, t, 2 * b11 - t, 2 * b33 - t, x, z, v
    return 2 * b33 - t, z, v, w, t, 2 * b11 - t, 2 * b22 - t, x, y, u


class Projector:
    """Nearest rotation of one pseudo frame per call, warm-started from the previous answers.

    The Newton steps of :func:`nearest_rotation` in plain Python floats (a numpy call per
    element costs more than the arithmetic for one 3x3 matrix). Newton runs on the
    Euler-parameter ratios ``d`` of the chart of the answer's largest quaternion component
    (regular there), started from a quadratic extrapolation of the last three answers:
    consecutive samples of a smooth stream are so close that one or two steps reach machine
    precision. Every answer is certified as in :func:`nearest_rotation`. A start that does not
    converge (a jump, the first call) restarts from the Shepperd pivot; if even that is not
    certified, the SVD answers (counted in ``fallbacks``).

    Parameters
    ----------
    reference : array_like, shape (3, 3), optional
        Rotation to start the first call from.
    max_steps : int
        Newton steps at most per start.

    Attributes
    ----------
    q : tuple of 4 floats or None
        The last answer as a unit quaternion (w, x, y, z), w >= 0.
    steps : int
        Newton steps the last call took.
    fallbacks : int
        Calls answered by the SVD.
    """

    __slots__ = ("q", "steps", "max_steps", "fallbacks", "_p", "_hist", "_rv")

    def __init__(self, reference=None, max_steps=4):
        self.max_steps = max_steps
        self.fallbacks = 0
        self.reset(reference)

    def reset(self, reference=None):
        """Forget the warm start and the rotation vector's branch."""
        self.q = None
        self._p = None
        self._hist = ()
        self._rv = None
        self.steps = 0
        if reference is not None:
            self._store(tuple(float(c) for c in matrix_to_quat(reference)), None, 0)

    def project(self, B):
        """Nearest rotation of one 3x3 matrix ``B``, as an ndarray (3, 3)."""
        B = np.asarray(B, dtype=float)
        if B.shape != (3, 3):
            raise RotationError(f"B must have shape (3, 3), got {B.shape}")
        return np.array(_quat_rows(self.step(B.T.ravel().tolist()))).reshape(3, 3)

    def step(self, b):
        """Nearest rotation of the pseudo frame whose columns ex, ey, ez are ``b``.

        Parameters
        ----------
        b : sequence of 9 floats
            ``(ex0, ex1, ex2, ey0, ey1, ey2, ez0, ez1, ez2)``: the columns of ``B``, in the
            order a frame spline stores them.

        Returns
        -------
        tuple of 4 floats
            Unit quaternion (w, x, y, z), w >= 0.

        Raises
        ------
        RotationError
            NaN / inf or ``det(B) <= 0``.
        """
        b11, b21, b31, b12, b22, b32, b13, b23, b33 = b
        B = (b11, b12, b13, b21, b22, b23, b31, b32, b33)
        det = _det9(B)
        if not _DET_LO < det < _DET_HI:      # far from unit scale, or bad (see _DET_LO)
            B = _unit_scale9(B)
            if not _det9(B) > 0:             # also catches NaN
                raise RotationError(f"pseudo frame has det <= 0 or a non-finite entry: {list(b)}")
        h = self._hist
        if h:
            K = _chart_horn(B, self._p)
            if len(h) == 3:       # quadratic extrapolation of the last three answers
                (a1, a2, a3), (b1, b2, b3), (c1, c2, c3) = h
                d = (3 * (a1 - b1) + c1, 3 * (a2 - b2) + c2, 3 * (a3 - b3) + c3)
            elif len(h) == 2:
                (a1, a2, a3), (b1, b2, b3) = h
                d = (2 * a1 - b1, 2 * a2 - b2, 2 * a3 - b3)
            else:
                d = h[0]
            if self._solve(K, d, self._p, h):
                return self.q
        return self._restart(B)

    def _solve(self, K, d, p, hist):
        """Newton from ``d`` in chart ``p``; store and return True if converged and certified."""
        mg = _MARGIN * (abs(K[0]) + 1.0)
        for n in range(1, self.max_steps + 1):
            try:
                dn, (m1, m2, m3) = _newton_solve(K, d)
            except ZeroDivisionError:    # f I - Kd exactly singular: not at a strict maximum
                return False
            if not (m1 > mg and m2 > mg * mg and m3 > mg * mg * mg):
                return False      # not near the maximum: restart
            step = abs(dn[0] - d[0]) + abs(dn[1] - d[1]) + abs(dn[2] - d[2])
            d = dn
            if step <= _STEP_TOL:
                s = 1.0 / math.sqrt(1 + d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                q = [0.0, 0.0, 0.0, 0.0]
                o = _CHART[p]
                q[p] = s
                q[o[0]], q[o[1]], q[o[2]] = d[0] * s, d[1] * s, d[2] * s
                if q[0] < 0:
                    q = [-q[0], -q[1], -q[2], -q[3]]
                self._store(tuple(q), d, n, hist)
                return True
        return False

    def _store(self, q, d, n, hist=()):
        """Keep the answer, its chart and the history the next prediction extrapolates."""
        self.q = q
        self.steps = n
        p = self._p
        if p is None or abs(q[p]) < 0.3:      # change charts only when this one gets poor
            p = max(range(4), key=lambda i: abs(q[i]))
            self._p = p
            o = _CHART[p]
            self._hist = ((q[o[0]] / q[p], q[o[1]] / q[p], q[o[2]] / q[p]),)
        else:
            self._hist = (d,) + tuple(hist[:2])

    def _restart(self, B):
        q0 = tuple(float(c[0]) for c in _shepperd(np.array(B, dtype=float).reshape(9, 1)))
        p = max(range(4), key=lambda i: abs(q0[i]))
        o = _CHART[p]
        self._p = p
        if self._solve(_chart_horn(B, p), (q0[o[0]] / q0[p], q0[o[1]] / q0[p], q0[o[2]] / q0[p]), p, ()):
            self._hist = self._hist[:1]            # no rate to extrapolate after a jump
            return self.q
        self.fallbacks += 1
        C = _svd_nearest(np.array(B, dtype=float).reshape(3, 3))
        self._p = None
        self._store(tuple(float(c[0]) for c in _positive(_shepperd(C.reshape(9, 1)))), None, 0)
        return self.q

    def rotvec(self, b):
        """Like :meth:`step`, returned as a rotation vector kept continuous with the last one.

        Returns
        -------
        tuple of 3 floats
            ``(rx, ry, rz)`` in rad; consecutive calls never jump by 2 pi (see
            :func:`continuous_rotvec`).
        """
        w, x, y, z = self.step(b)
        n = math.sqrt(x * x + y * y + z * z)
        rv = self._rv
        if n < 1e-8:
            sc = 2.0 / w                      # angle / n -> 2 / w, relative error n^2 / 3
            out = (x * sc, y * sc, z * sc)
            if rv is not None and rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2] > 9.0:
                out = tuple(continuous_rotvec(out, rv).tolist())
        else:
            theta = 2.0 * math.atan2(n, w)
            if rv is not None and (theta > 3.0 or rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2] > 9.0):
                # near pi, or already on another branch: the equivalent vector nearest the last
                ux, uy, uz = x / n, y / n, z / n
                a = theta + _TWO_PI * round((rv[0] * ux + rv[1] * uy + rv[2] * uz - theta) / _TWO_PI)
                out = (a * ux, a * uy, a * uz)
            else:
                sc = theta / n
                out = (x * sc, y * sc, z * sc)
        self._rv = out
        return out
