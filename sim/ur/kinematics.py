"""UR arm kinematics: DH forward kinematics and the closed-form inverse (8 solutions).

Pure-float scalar code: the simulated controller calls it every 2 ms, where numpy's per-call
overhead on 4x4 matrices would cost more than the arithmetic.

Conventions
-----------
Standard DH parameters as Universal Robots publish them (``a``, ``d``, ``alpha`` per joint, m and
rad, e.g. ``configs/robots/ur5e.toml``); joint ``i`` contributes
``A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``. A pose is ``[x, y, z, rx, ry, rz]`` (m, rotation
vector) in the controller's base frame, the form URScript's ``get_actual_tcp_pose()`` reports:
the TCP, i.e. the flange composed with the active tool offset (``set_tcp``; none by default,
then the TCP is the flange).

The inverse follows the usual decoupling for UR arms (K. P. Hawkins, "Analytic inverse
kinematics for the Universal Robots UR-5/UR-10 arms", Georgia Tech, 2013): the wrist centre
``p - d6 z`` fixes ``q1`` (shoulder left / right), the z row of ``A1^-1 T`` fixes ``q5``
(wrist up / down) and then ``q6``; what is left is a planar two-link arm for ``q2``, ``q3``
(elbow up / down) and the sum ``q2 + q3 + q4``.
"""

from __future__ import annotations

import math

from motionctl.so3 import rotvec_of_quat

__all__ = ["URKinematics", "rotvec_to_matrix", "matrix_to_rotvec", "quat_to_matrix",
           "matrix_to_quat", "pose_to_transform", "transform_to_pose", "pose_trans", "IKError"]

_TWO_PI = 2.0 * math.pi


class IKError(ValueError):
    """The pose has no inverse kinematics solution (out of reach or at a singular boundary)."""


# ------------------------------------------------------------------ rotations (pure floats)

def rotvec_to_matrix(rx, ry, rz):
    """Rotation vector -> rotation matrix as 9 floats, row major (Rodrigues' formula)."""
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-16:
        # second order: R = I + K + K^2 / 2
        return (1.0 - 0.5 * (ry * ry + rz * rz), -rz + 0.5 * rx * ry, ry + 0.5 * rx * rz,
                rz + 0.5 * rx * ry, 1.0 - 0.5 * (rx * rx + rz * rz), -rx + 0.5 * ry * rz,
                -ry + 0.5 * rx * rz, rx + 0.5 * ry * rz, 1.0 - 0.5 * (rx * rx + ry * ry))
    th = math.sqrt(th2)
    s = math.sin(th) / th
    c = (1.0 - math.cos(th)) / th2
    return (1.0 - c * (ry * ry + rz * rz), -s * rz + c * rx * ry, s * ry + c * rx * rz,
            s * rz + c * rx * ry, 1.0 - c * (rx * rx + rz * rz), -s * rx + c * ry * rz,
            -s * ry + c * rx * rz, s * rx + c * ry * rz, 1.0 - c * (rx * rx + ry * ry))


def matrix_to_quat(R):
    """Row-major rotation matrix (9 floats) -> unit quaternion (w, x, y, z), w >= 0 (Shepperd)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    tr = r00 + r11 + r22
    if tr >= r00 and tr >= r11 and tr >= r22:
        s = 2.0 * math.sqrt(max(1.0 + tr, 1e-300))
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 1e-300))
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 - r00 + r11 - r22, 1e-300))
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 - r00 - r11 + r22, 1e-300))
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return w * n, x * n, y * n, z * n


def quat_to_matrix(w, x, y, z):
    """Unit quaternion (w, x, y, z) -> row-major rotation matrix (9 floats)."""
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def matrix_to_rotvec(R):
    """Row-major rotation matrix -> rotation vector, angle in [0, pi]."""
    return rotvec_of_quat(*matrix_to_quat(R))


def pose_to_transform(pose):
    """``[x, y, z, rx, ry, rz]`` -> rigid transform as a 3x4 row-major 12-tuple."""
    R = rotvec_to_matrix(pose[3], pose[4], pose[5])
    return (R[0], R[1], R[2], pose[0], R[3], R[4], R[5], pose[1], R[6], R[7], R[8], pose[2])


def transform_to_pose(T):
    """3x4 row-major rigid transform -> ``(x, y, z, rx, ry, rz)``."""
    rv = matrix_to_rotvec((T[0], T[1], T[2], T[4], T[5], T[6], T[8], T[9], T[10]))
    return (T[3], T[7], T[11]) + rv


def pose_trans(p_from, p_from_to):
    """URScript ``pose_trans``: the pose ``p_from_to`` (given in the frame ``p_from``) in the
    base frame, i.e. the transform product ``p_from * p_from_to``."""
    return transform_to_pose(_mul(pose_to_transform(p_from), pose_to_transform(p_from_to)))


# ------------------------------------------------------------------------ DH kinematics

def _dh(q, a, d, ca, sa):
    """Joint transform A = Rz(q) Tz(d) Tx(a) Rx(alpha) as 12 floats (3x4, row major)."""
    c, s = math.cos(q), math.sin(q)
    return (c, -s * ca, s * sa, a * c,
            s, c * ca, -c * sa, a * s,
            0.0, sa, ca, d)


def _mul(A, B):
    """Product of two rigid transforms given as 3x4 row-major 12-tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11 = B
    return (a0 * b0 + a1 * b4 + a2 * b8, a0 * b1 + a1 * b5 + a2 * b9, a0 * b2 + a1 * b6 + a2 * b10,
            a0 * b3 + a1 * b7 + a2 * b11 + a3,
            a4 * b0 + a5 * b4 + a6 * b8, a4 * b1 + a5 * b5 + a6 * b9, a4 * b2 + a5 * b6 + a6 * b10,
            a4 * b3 + a5 * b7 + a6 * b11 + a7,
            a8 * b0 + a9 * b4 + a10 * b8, a8 * b1 + a9 * b5 + a10 * b9, a8 * b2 + a9 * b6 + a10 * b10,
            a8 * b3 + a9 * b7 + a10 * b11 + a11)


def _inv(A):
    """Inverse of a rigid transform (3x4 row-major)."""
    r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = A
    return (r00, r10, r20, -(r00 * px + r10 * py + r20 * pz),
            r01, r11, r21, -(r01 * px + r11 * py + r21 * pz),
            r02, r12, r22, -(r02 * px + r12 * py + r22 * pz))


def _wrap_near(angle, ref):
    """``angle + 2 pi k`` nearest ``ref``, kept within the joints' range [-2 pi, 2 pi]."""
    a = angle + _TWO_PI * round((ref - angle) / _TWO_PI)
    if a > _TWO_PI:
        a -= _TWO_PI
    elif a < -_TWO_PI:
        a += _TWO_PI
    return a


class URKinematics:
    """Forward and inverse kinematics of one UR model.

    Parameters
    ----------
    a, d, alpha : sequence of 6 float
        Standard DH parameters (m, m, rad), as in a robot config's ``[kinematics]`` table.

    Raises
    ------
    ValueError
        If the parameters do not have the UR structure (``a = [0, a2, a3, 0, 0, 0]``,
        ``alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]``) the closed-form inverse relies on.

    Notes
    -----
    :meth:`forward` and :meth:`inverse` work on the TCP, the flange composed with the active
    tool offset (:meth:`set_tcp`, URScript ``set_tcp``; zero by default, then TCP = flange);
    :meth:`forward_flange`, :meth:`forward_matrix` and :meth:`inverse_all` always on the flange.
    """

    def __init__(self, a, d, alpha):
        a, d, alpha = [list(map(float, v)) for v in (a, d, alpha)]
        if not (len(a) == len(d) == len(alpha) == 6):
            raise ValueError(f"DH parameters need 6 entries each, got a={a} d={d} alpha={alpha}")
        h = math.pi / 2
        want = [h, 0.0, 0.0, h, -h, 0.0]
        if any(abs(x - y) > 1e-9 for x, y in zip(alpha, want)) or any(
                abs(a[i]) > 1e-12 for i in (0, 3, 4, 5)) or any(abs(d[i]) > 1e-12 for i in (1, 2)):
            raise ValueError("not a UR arm's DH structure: need a = [0, a2, a3, 0, 0, 0], "
                             "d = [d1, 0, 0, d4, d5, d6], alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]; "
                             f"got a={a} d={d} alpha={alpha}")
        self.a, self.d, self.alpha = a, d, alpha
        self._ca = [math.cos(x) for x in alpha]
        self._sa = [math.sin(x) for x in alpha]
        self.reach = abs(a[1]) + abs(a[2]) + d[3] + d[4] + d[5]
        self.tcp = (0.0,) * 6
        self._tcp_T = self._tcp_inv = None   # None: no offset (skip two matrix products a call)

    def set_tcp(self, tcp):
        """Make ``tcp`` (``[x, y, z, rx, ry, rz]`` in the flange frame) the active tool offset.

        Raises
        ------
        ValueError
            Not 6 finite numbers.
        """
        tcp = tuple(float(x) for x in tcp)
        if len(tcp) != 6 or not all(math.isfinite(x) for x in tcp):
            raise ValueError(f"a TCP offset needs 6 finite numbers, got {list(tcp)}")
        self.tcp = tcp
        if any(tcp):
            self._tcp_T = pose_to_transform(tcp)
            self._tcp_inv = _inv(self._tcp_T)
        else:
            self._tcp_T = self._tcp_inv = None

    @classmethod
    def from_config(cls, config):
        """From a :class:`motionctl.config.RobotConfig` with a ``[kinematics]`` table."""
        k = config.kinematics
        try:
            return cls(k["a"], k["d"], k["alpha"])
        except KeyError as e:
            raise ValueError(f"{config.path}: [kinematics] needs a, d, alpha; missing {e}") from None

    # -- forward -------------------------------------------------------------------------------
    def forward_matrix(self, q):
        """Flange transform for joint angles ``q`` (6 rad) as a 3x4 row-major 12-tuple."""
        a, d, ca, sa = self.a, self.d, self._ca, self._sa
        T = _dh(q[0], a[0], d[0], ca[0], sa[0])
        for i in range(1, 6):
            T = _mul(T, _dh(q[i], a[i], d[i], ca[i], sa[i]))
        return T

    def forward_flange(self, q):
        """Flange pose ``(x, y, z, rx, ry, rz)`` for joint angles ``q``."""
        return transform_to_pose(self.forward_matrix(q))

    def forward(self, q, tcp=None):
        """TCP pose ``(x, y, z, rx, ry, rz)`` for joint angles ``q``: the flange composed with
        ``tcp`` if given (URScript ``get_forward_kin(q, tcp)``), else with the active offset."""
        T = self.forward_matrix(q)
        if tcp is not None:
            if any(tcp):
                T = _mul(T, pose_to_transform(tcp))
        elif self._tcp_T is not None:
            T = _mul(T, self._tcp_T)
        return transform_to_pose(T)

    # -- inverse -------------------------------------------------------------------------------
    def inverse_all(self, pose=None, *, matrix=None, q6_default=0.0):
        """Every closed-form solution (up to 8) for a flange pose, as lists of 6 angles.

        Parameters
        ----------
        pose : sequence of 6 float, optional
            ``[x, y, z, rx, ry, rz]``.
        matrix : 12-tuple, optional
            The pose as a 3x4 row-major transform instead.
        q6_default : float
            ``q6`` used at a wrist singularity (``sin q5 = 0``), where only ``q4 + q6`` counts.

        Returns
        -------
        list of list of float
            Raw angles in (-pi, pi]; empty if the pose is out of reach.
        """
        T = pose_to_transform(pose) if matrix is None else matrix
        a2, a3 = self.a[1], self.a[2]
        d1, d4, d5, d6 = self.d[0], self.d[3], self.d[4], self.d[5]
        ca, sa = self._ca, self._sa
        r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = T
        sols = []
        # q1 from the wrist centre p5 = p - d6 z: sin(q1 - phi) = d4 / |p5_xy|
        x5, y5 = px - d6 * r02, py - d6 * r12
        rho = math.hypot(x5, y5)
        if rho < abs(d4) - 1e-12 or rho == 0.0:
            return sols
        phi = math.atan2(y5, x5)
        asn = math.asin(max(-1.0, min(1.0, d4 / rho)))
        for q1 in (phi + asn, phi + math.pi - asn):
            s1, c1 = math.sin(q1), math.cos(q1)
            # z row of the rotation of A1^-1 T = (s5 c6, -s5 s6, c5); from the rotation rather
            # than from acos of the position, so q5 near 0 (the wrist singularity) stays exact
            A = s1 * r00 - c1 * r10
            B = s1 * r01 - c1 * r11
            c5 = s1 * r02 - c1 * r12
            s5m = math.hypot(A, B)
            for s5 in (s5m, -s5m):
                q5 = math.atan2(s5, c5)
                if s5m < 1e-9:        # wrist singular: q6 and q2 + q3 + q4 turn about one axis
                    q6 = q6_default
                else:
                    q6 = math.atan2(-B / s5, A / s5)
                A1 = _dh(q1, 0.0, d1, ca[0], sa[0])
                A5 = _dh(q5, 0.0, d5, ca[4], sa[4])
                A6 = _dh(q6, 0.0, d6, ca[5], sa[5])
                T14 = _mul(_mul(_inv(A1), T), _inv(_mul(A5, A6)))
                x, y = T14[3], T14[7]
                c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
                if abs(c3) > 1.0 + 1e-6:   # a little over 1: the arm at full stretch, rounded
                    continue
                c3 = max(-1.0, min(1.0, c3))
                q3a = math.acos(c3)
                for q3 in (q3a, -q3a):
                    s3 = math.sin(q3)
                    q2 = math.atan2(y, x) - math.atan2(a3 * s3, a2 + a3 * c3)
                    q234 = math.atan2(T14[4], T14[0])
                    q4 = q234 - q2 - q3
                    sols.append([q1, q2, q3, q4, q5, q6])
        for s in sols:
            for i in range(6):
                s[i] = math.remainder(s[i], _TWO_PI)
        return sols

    def inverse(self, pose, q_near):
        """The solution nearest ``q_near`` (each angle shifted by 2 pi k toward it).

        Parameters
        ----------
        pose : sequence of 6 float
            TCP pose ``[x, y, z, rx, ry, rz]`` (the flange's while no TCP offset is set).
        q_near : sequence of 6 float
            Reference joint angles (the current ones): picks the branch and the turn.

        Returns
        -------
        list of 6 float

        Raises
        ------
        IKError
            No solution.
        """
        if self._tcp_inv is None:
            sols = self.inverse_all(pose, q6_default=q_near[5])
        else:
            sols = self.inverse_all(matrix=_mul(pose_to_transform(pose), self._tcp_inv),
                                    q6_default=q_near[5])
        if not sols:
            raise IKError(f"no inverse kinematics solution for pose {list(pose)}")
        best, best_d = None, math.inf
        for s in sols:
            w = [_wrap_near(s[i], q_near[i]) for i in range(6)]
            dist = 0.0
            for i in range(6):
                e = w[i] - q_near[i]
                dist += e * e
            if dist < best_d:
                best, best_d = w, dist
        return best
