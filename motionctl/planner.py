"""``plan(program) -> Trajectory``: key poses -> pseudo moving frame -> time law -> preflight.

Steps (method.md §2-§3, §5):

1. Effective limits: the program's, tightened by the robot's, and by its per-cycle step limits
   times its control rate (a path that obeys these never trips the loop's step check).
2. Key poses in the robot's workspace; not all the same pose.
3. Parameter values: the user's times, else chord / centripetal spacing (:mod:`.timing`).
4. The spline (:mod:`.spline`): interpolation through the key poses, or least-squares
   approximation of a dense demonstration within its tolerances.
5. Degeneracy: key orientations far apart make ``B(t)`` far from a rotation (the bound (8) of
   the paper fails). The planner requires, on a dense sampling, ``max|B^T B - I| <=``
   :data:`MAX_DEFECT` and ``det B >=`` :data:`MIN_DET`. Why these values: with every entry of
   ``B^T B - I`` within ε = 0.05, Gershgorin puts the eigenvalues of ``B^T B`` in 1 ± 3ε, so
   the singular values of B lie in [0.92, 1.07] and the eigenvalues ``σ_i + σ_j`` of the
   projection's Jacobian ``G = tr(S) I - S`` (spline.kinematics) within 8% of a rotation's 2:
   the projected frame turns at the pseudo frame's rate to within 8%, the Newton projection
   converges in 2-3 steps, and the peaks the time law sees are the ones streamed. ε alone
   allows det B down to 0.92³ = 0.78; ``det B >= 0.9`` also rules out one axis collapsing while
   the others stay orthonormal. Measured for a steady turn about one axis, the thresholds hold
   with key orientations up to about 20 degrees apart (two poses theta apart: defect exactly
   sin^2(theta/2), 0.067 at 30 degrees), and both quantities shrink like h^(k+1)
   (paper eq. 8) when key poses are added, so a violation is repaired by inserting key poses
   on the geodesic (``so3.geodesic`` for the rotation, linear for the position, times at the
   midpoint) between the offending neighbours, round after round, until the thresholds hold;
   or, with ``insert=False``, it is
   refused with the waypoints named.
6. Time law: with no user times, one uniform scale meets every limit (the binding one with
   equality); with user times, a limit violation is an error saying which limit, where and by
   how much, unless ``fit_limits`` stretches the times to fit (never shrinks them).
7. Preflight: peaks vs limits, pseudo-frame quality, the path's box vs the robot's workspace
   (a sample outside is an error naming the time and the waypoints around it).
"""

from __future__ import annotations

import math

import numpy as np

from . import so3
from .config import Limits, RobotConfig
from .errors import PlanningError
from .program import Program, load_program
from .report import PreflightReport
from .safety import WORKSPACE_TOL
from .spline import FrameQuality, FrameSpline
from .timing import LimitCheck, LimitPeak, check_limits, scale_factor, spacing, violation_message

__all__ = ["Trajectory", "plan", "plan_file", "MAX_DEFECT", "MIN_DET", "SAMPLES_PER_SPAN"]

#: Largest orthogonality defect max|B^T B - I| accepted on the dense sampling.
MAX_DEFECT = 0.05
#: Smallest det(B) accepted on the dense sampling.
MIN_DET = 0.9
#: Dense sampling: points per polynomial piece (per key-pose interval when interpolating).
SAMPLES_PER_SPAN = 16
#: Rounds of geodesic insertion before giving up (each halves the offending intervals).
MAX_INSERT_ROUNDS = 12


class Trajectory:
    """A planned motion from rest at t = 0 to rest at t = ``duration``.

    Attributes
    ----------
    duration : float
        s.
    robot : RobotConfig
    limits : Limits
        Effective limits (SI).
    spline : FrameSpline
        The 12-component pseudo-frame spline on the final time axis.
    report : PreflightReport
    lookahead_time, gain : float or None
        The program's servo overrides (None: the robot's default).
    key_times, key_positions, key_rotations : ndarray
        The key poses actually interpolated (inserted ones included) and their times.
    program : Program
    """

    def __init__(self, *, program, robot, limits, spline, report, key_times, key_positions,
                 key_rotations):
        self.program = program
        self.robot: RobotConfig = robot
        self.limits: Limits = limits
        self.spline: FrameSpline = spline
        self.report: PreflightReport = report
        self.duration = float(spline.t_end - spline.t_start)
        self.key_times = key_times
        self.key_positions = key_positions
        self.key_rotations = key_rotations
        self.lookahead_time = program.servo.get("lookahead_time")
        self.gain = program.servo.get("gain")

    def sample(self, t):
        """Exact frame at scalar ``t`` (clamped to [0, duration]): ``p (3,)``, ``R (3, 3)``."""
        P, R = self.spline.frames(float(t))
        return P, R

    def sample_many(self, ts):
        """Exact frames at the times ``ts``: ``P (n, 3)``, ``R (n, 3, 3)``."""
        return self.spline.frames(np.asarray(ts, dtype=float).reshape(-1))

    def pseudo(self, t):
        """Raw pseudo frame at scalar ``t``: ``p (3,)``, ``B (3, 3)`` (not a rotation)."""
        return self.spline.pseudo(float(t))

    def evaluator(self):
        """Fast scalar evaluator ``f(t) -> 12 floats`` (see :meth:`FrameSpline.evaluator`)."""
        return self.spline.evaluator()

    def _pose(self, t):
        p, R = self.sample(t)
        return np.concatenate([p, so3.matrix_to_rotvec(R)])

    def start_pose(self) -> np.ndarray:
        """``[x, y, z, rx, ry, rz]`` at t = 0 (m, rotation vector)."""
        return self._pose(0.0)

    def end_pose(self) -> np.ndarray:
        """``[x, y, z, rx, ry, rz]`` at t = duration."""
        return self._pose(self.duration)

    def __repr__(self):
        return (f"Trajectory({self.robot.name}, {self.duration:.3f} s, {len(self.key_times)} key poses, "
                f"degree {self.spline.degree})")


def effective_limits(program: Program, robot: RobotConfig) -> Limits:
    """Program limits tightened by the robot's and by its per-cycle step limits x rate."""
    step = Limits(max_speed=robot.max_step * robot.rate_hz,
                  max_angular_speed=robot.max_step_angle * robot.rate_hz)
    return program.limits.tightest(robot.limits).tightest(step)


def _where(t, times, src):
    """Words for a time: at a waypoint, or between the two waypoints around it."""
    j = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
    a, b = src[j], src[j + 1]
    lo, hi = int(math.floor(a)), int(math.ceil(b))
    if abs(t - times[j]) < 1e-9 and a == lo:
        return f"at waypoints[{lo}]"
    if abs(t - times[j + 1]) < 1e-9 and b == hi:
        return f"at waypoints[{hi}]"
    return f"between waypoints[{lo}] and waypoints[{hi}]"


def _span_quality(spline, times):
    """Per key interval: max defect and min det over a dense sampling (and the samples)."""
    ts = spline.dense_times(SAMPLES_PER_SPAN, breaks=times)
    _, B = spline.pseudo(ts)
    det, _, defect = FrameSpline.defects(B, singular=False)
    ns = len(times) - 1
    d = defect[:-1].reshape(ns, SAMPLES_PER_SPAN).max(axis=1)
    d[-1] = max(d[-1], defect[-1])
    m = det[:-1].reshape(ns, SAMPLES_PER_SPAN).min(axis=1)
    m[-1] = min(m[-1], det[-1])
    return d, m


def _interpolate(program, tau, P, R, insert, name):
    """Interpolate, inserting geodesic key poses until the pseudo frame is good enough.

    ``src`` gives, per key pose, its waypoint index (inserted ones: fractional, between).
    """
    k = program.degree
    src = np.arange(len(tau), dtype=float)
    for _ in range(MAX_INSERT_ROUNDS + 1):
        try:
            spline = FrameSpline.interpolate(tau, P, R, k)
        except (np.linalg.LinAlgError, ValueError) as e:   # key times beyond what doubles resolve
            raise PlanningError(f"{name}: cannot interpolate key poses at times {tau[0]:.6g} .. "
                                f"{tau[-1]:.6g} s ({e}); are the limits or times sensible?") from None
        dmax, dmin = _span_quality(spline, tau)
        bad = (dmax > MAX_DEFECT) | (dmin < MIN_DET)
        if not bad.any():
            return spline, tau, P, R, src
        if not insert:
            pairs = []
            for j in np.nonzero(bad)[0]:
                lo, hi = int(math.floor(src[j])), int(math.ceil(src[j + 1]))
                ang = math.degrees(float(so3.angle_between(R[j], R[j + 1])))
                why = "" if ang >= 1.0 else ", spilled over from the neighbouring turn"
                pairs.append(f"waypoints[{lo}] and waypoints[{hi}] ({ang:.1f} deg apart: "
                             f"max|B^T B - I| {dmax[j]:.3g}, min det {dmin[j]:.3g}{why})")
            raise PlanningError(
                f"{name}: key orientations too far apart, the pseudo frame is degenerate "
                f"(needs max|B^T B - I| <= {MAX_DEFECT:g} and det B >= {MIN_DET:g}) between "
                + "; ".join(pairs[:8]) + ("; ..." if len(pairs) > 8 else "")
                + ". Add key poses between them, or plan with insertion (the default)")
        if len(tau) > 50_000:
            break
        j = np.nonzero(bad)[0]
        mid_t = 0.5 * (tau[j] + tau[j + 1])
        mid_p = 0.5 * (P[j] + P[j + 1])
        mid_R = so3.geodesic(R[j], R[j + 1], np.full(len(j), 0.5))
        mid_s = 0.5 * (src[j] + src[j + 1])
        tau = np.insert(tau, j + 1, mid_t)
        P = np.insert(P, j + 1, mid_p, axis=0)
        R = np.insert(R, j + 1, mid_R, axis=0)
        src = np.insert(src, j + 1, mid_s)
    raise PlanningError(f"{name}: the pseudo frame stays degenerate after {MAX_INSERT_ROUNDS} "
                        "rounds of key-pose insertion (max|B^T B - I| "
                        f"{dmax.max():.3g}); check the waypoints' orientations")


def _scaled_check(check: LimitCheck, s: float) -> LimitCheck:
    return LimitCheck(tuple(LimitPeak(name=p.name, label=p.label, unit=p.unit,
                                      peak=p.peak / s ** p.exponent, t=p.t * s, limit=p.limit,
                                      exponent=p.exponent) for p in check.peaks))


def plan(program: Program, *, fit_limits: bool = False, insert: bool = True) -> Trajectory:
    """Plan a program into a rest-to-rest trajectory with a preflight report.

    Parameters
    ----------
    program : Program
    fit_limits : bool
        With user times: stretch them uniformly to meet the limits instead of refusing.
    insert : bool
        Repair a degenerate pseudo frame by inserting geodesic key poses (default); if False,
        refuse it.

    Returns
    -------
    Trajectory

    Raises
    ------
    PlanningError
        A key pose or the path outside the workspace, zero-length motion, user times over a
        limit (without ``fit_limits``), a degenerate pseudo frame (with ``insert=False``), an
        approximation that cannot meet its tolerances.
    ProgramError
        Unknown robot, servo overrides out of the driver's range.
    """
    name = program.path or program.name or "program"
    robot = program.robot_config()
    program.check_servo(robot)
    limits = effective_limits(program, robot)
    P = np.array(program.positions)
    R = np.array(program.rotations)
    n = len(P)

    lo, hi = robot.workspace_min - WORKSPACE_TOL, robot.workspace_max + WORKSPACE_TOL   # rounding
    inside = np.all(P >= lo, axis=1) & np.all(P <= hi, axis=1)
    for i in np.nonzero(~inside)[0]:
        raise PlanningError(
                f"{name}: waypoints[{i}] position {np.round(P[i], 6).tolist()} m is outside "
                f"{robot.name}'s workspace box {robot.workspace_min.tolist()} .. "
                f"{robot.workspace_max.tolist()} m")
    moved = np.linalg.norm(P - P[0], axis=1).max() + so3.angle_between(R[0], R).max()
    if not moved > 1e-9:
        raise PlanningError(f"{name}: waypoints: zero-length motion: all {n} waypoints are the same pose "
                            f"(position {np.round(P[0], 6).tolist()} m)")

    user = program.times is not None
    if user:
        tau = np.array(program.times, dtype=float)
    else:
        try:
            tau = spacing(P, R, limits, centripetal=program.spacing == "centripetal")
        except PlanningError as e:  # two equal consecutive key poses: say which file
            raise PlanningError(f"{name}: {e}") from None

    if program.mode == "interpolate":
        spline, tau, P, R, src = _interpolate(program, tau, P, R, insert, name)
    else:
        try:
            spline = FrameSpline.approximate(tau, P, R, program.degree,
                                             position_tol=program.position_tol_si,
                                             angle_tol=program.angle_tol_si,
                                             max_defect=MAX_DEFECT, min_det=MIN_DET)
        except PlanningError as e:
            raise PlanningError(f"{name}: {e}") from None
        src = np.arange(n, dtype=float)

    check = check_limits(spline, limits, SAMPLES_PER_SPAN)
    try:
        if user:
            if check.violations():
                if not fit_limits:
                    raise PlanningError(violation_message(check, lambda t: _where(t, tau, src)))
                s = scale_factor(check)
                timing = f"user times stretched by {s:.4g}x to fit the limits (--fit-limits)"
            else:
                s = 1.0
                timing = "user times, within the limits"
        else:
            s = scale_factor(check)
            timing = (f"{program.spacing} spacing, scaled to the limits (binding: "
                      f"{check.binding.name})")
    except PlanningError as e:   # say which file
        raise PlanningError(f"{name}: {e}") from None
    if s != 1.0:
        spline = spline.scaled(s)
        check = _scaled_check(check, s)
        tau = tau * s

    # preflight: workspace along the path, and quality, on the final time axis
    ts = spline.dense_times(SAMPLES_PER_SPAN)
    Ps, Bs = spline.pseudo(ts)
    out = np.nonzero(~(np.all(Ps >= lo, axis=1) & np.all(Ps <= hi, axis=1)))[0]
    if len(out):
        i = out[0]
        raise PlanningError(
            f"{name}: the path leaves {robot.name}'s workspace box {robot.workspace_min.tolist()} "
            f".. {robot.workspace_max.tolist()} m at t = {ts[i]:.3f} s ({_where(ts[i], tau, src)}) "
            f"at {np.round(Ps[i], 4).tolist()} m (the spline overshoots there); move those "
            "waypoints inward or add one between them")
    det, smin, defect = FrameSpline.defects(Bs)
    ia, ib = int(np.argmin(det)), int(np.argmax(defect))
    quality = FrameQuality(min_det=float(det[ia]), min_singular=float(smin.min()),
                           max_defect=float(defect[ib]), t_min_det=float(ts[ia]),
                           t_max_defect=float(ts[ib]), samples=len(ts))

    kmin, kmax = program.positions.min(axis=0), program.positions.max(axis=0)
    inserted_between = []
    if len(src) > n:
        orig = np.nonzero(src == np.round(src))[0]
        for a, b in zip(orig[:-1], orig[1:]):
            if b - a > 1:
                inserted_between.append((int(src[a]), int(src[b]), int(b - a - 1)))
    servo = dict(robot.servo)
    servo.update(program.servo)
    servo = {k: v for k, v in servo.items() if isinstance(v, (int, float))}
    vpk = check["max_speed"].peak
    wpk = check["max_angular_speed"].peak
    report = PreflightReport(
        program=str(name), robot=robot.name, mode=program.mode, degree=program.degree,
        waypoints=n, key_poses=len(tau) if program.mode == "interpolate" else n,
        inserted=len(src) - n, inserted_between=tuple(inserted_between),
        n_control=spline.n_control, timing=timing, time_scale=s, duration=spline.t_end,
        limits=check, quality=quality, quality_thresholds=(MAX_DEFECT, MIN_DET),
        bounds_min=Ps.min(axis=0), bounds_max=Ps.max(axis=0),
        workspace_min=robot.workspace_min, workspace_max=robot.workspace_max,
        overshoot=float(max(0.0, np.max(kmin - Ps.min(axis=0)), np.max(Ps.max(axis=0) - kmax))),
        rate_hz=robot.rate_hz, max_step=robot.max_step, max_step_angle=robot.max_step_angle,
        step=vpk / robot.rate_hz, step_angle=wpk / robot.rate_hz,
        position_error=spline.position_error, angle_error=spline.angle_error,
        position_tol=program.position_tol_si, angle_tol=program.angle_tol_si, servo=servo)
    return Trajectory(program=program, robot=robot, limits=limits, spline=spline, report=report,
                      key_times=tau, key_positions=P, key_rotations=R)


def plan_file(path, *, fit_limits: bool = False, insert: bool = True) -> Trajectory:
    """``plan(load_program(path), ...)``: what ``motionctl plan PROGRAM`` does."""
    return plan(load_program(path), fit_limits=fit_limits, insert=insert)
