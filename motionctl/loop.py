"""The fixed-rate streaming loop: trajectory -> exact rotation -> safety -> arm, every period.

One cycle (slot ``k``, scheduled ``k * period`` after the start)::

    t = min(k * period, duration)
    f = evaluator(t)                      # 12 floats: origin, then the columns of the pseudo frame
    rv = projector.rotvec(f[3:])          # nearest rotation, warm-started; rotvec kept continuous
    monitor.check(...)                    # NaN guard, workspace box, step limits
    robot.servo((px, py, pz, rx, ry, rz))
    actual = robot.actual_pose(); monitor.check_following(...); log row i

Everything the cycle needs (evaluator, projector, limits as floats, log buffers for every slot)
is built before the first cycle; nothing in it writes to disk. A cycle that wakes a full period
late or more skips the slots it can no longer honour and samples the trajectory at the time of
the slot it is in: the stream never falls behind the clock (the step limits scale with the
periods elapsed). Every way out (the end, a safety violation, a robot fault, any exception,
KeyboardInterrupt) stops the arm and writes the log.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass

import numpy as np

from . import so3
from .clock import RealClock
from .errors import MotionError, RotationError, SafetyError
from .log import RunLog, TimingStats, TrackingStats
from .safety import LimitViolation, SafetyMonitor, check_start_pose, non_finite, pose_distance

__all__ = ["ControlLoop", "RunResult", "MAX_SLOTS"]

#: Most cycles one run may take: the log is preallocated for every one (144 bytes each, so
#: about 1.4 GB), about 5.5 h at 500 Hz. A longer trajectory (tiny limits, a huge rate) is
#: refused before anything is allocated or sent.
MAX_SLOTS = 10_000_000


@dataclass
class RunResult:
    """What one run did.

    Attributes
    ----------
    status : str
        ``"completed"``, ``"failed"`` or ``"interrupted"``.
    error : BaseException or None
        What ended a run that did not complete.
    log : RunLog
        The per-cycle log (also saved to the loop's ``log_path`` / ``csv_path``).
    timing : TimingStats
    tracking : TrackingStats
    wall_time : float
        Real seconds the streaming took (perf_counter), for the real-time factor.
    duration : float
        Trajectory duration, s.
    virtual : bool
        Whether the clock was virtual.
    """

    status: str
    error: BaseException | None
    log: RunLog
    timing: TimingStats
    tracking: TrackingStats
    wall_time: float
    duration: float
    virtual: bool

    @property
    def cycles(self) -> int:
        """Targets sent."""
        return self.log.n

    @property
    def realtime_factor(self) -> float:
        """Trajectory seconds per real second of streaming (>> 1 on a virtual clock)."""
        return self.duration / self.wall_time if self.wall_time > 0 else math.inf

    def __str__(self):
        head = (f"run: {self.status}, {self.cycles} cycles over {self.duration:.3f} s of trajectory, "
                f"{'virtual' if self.virtual else 'real'} clock, {self.wall_time:.3f} s wall")
        if self.virtual and self.cycles and self.wall_time > 0:
            head += f" ({self.realtime_factor:.0f}x real time)"
        if self.error is not None:
            head += f"\n  stopped by: {type(self.error).__name__}: {self.error}"
        meta = self.log.meta
        if meta.get("settled") is True:
            head += f"\n  end pose reached {1000 * meta['settle_time']:.0f} ms after the last slot"
        elif meta.get("settled") is False:
            head += (f"\n  end pose NOT reached within {meta['settle_time']:.2f} s of holding it: "
                     f"{1000 * meta['settle_distance']:.1f} mm away")
        return "\n".join([head, str(self.timing), str(self.tracking)])


class ControlLoop:
    """Stream a trajectory to a robot at the robot's control rate.

    Parameters
    ----------
    trajectory : Trajectory
        From :func:`motionctl.planner.plan` (or any object with ``duration``, ``robot``,
        ``limits``, ``evaluator()``, ``sample(t)``, ``start_pose()``; ``lookahead_time`` and
        ``gain`` optional).
    robot : Robot
        A connected driver. A driver with ``bind_clock`` (the mock) is given this loop's clock;
        one with ``set_servo_parameters`` gets the trajectory's lookahead / gain overrides.
    clock : RealClock or VirtualClock, optional
        Default: a new :class:`RealClock`.
    log_path, csv_path : str or path, optional
        Where to save the log after the run (``.npz``, ``.csv``); written on every exit path.
    move_to_start : bool, optional
        If the arm is not at the start pose, move it there first (``robot.move_to``, slowly)
        instead of refusing.
    start_tolerance, start_angle_tolerance : float, optional
        Start-pose tolerance, m and rad (default 2 mm, 0.02 rad).
    approach_speed, approach_acceleration : float, optional
        Speed and acceleration of the move to the start (default a quarter of the
        trajectory's limits, at most 0.1 m/s and 0.5 m/s^2).
    margin : float, optional
        Headroom of the step limits over ``speed * period`` (see :class:`SafetyMonitor`).
    following : (float, float), "auto" or None, optional
        Following-error bound of actual vs commanded pose (m, rad). ``"auto"`` (default):
        twice the distance the trajectory's top speed covers in the servo lag, plus 10 mm /
        0.05 rad. ``None``: not checked.
    precheck : bool, optional
        Before streaming, run the cycle's sample -> project -> checks over every slot without
        the robot, so a violation is refused before the arm moves (default True).
    max_late : float, optional
        A cycle that wakes more than this late (s) ends the run with a :class:`SafetyError`
        before it sends anything: after such a stall the arm has stopped following, and
        skipping ahead would command a jump (default the larger of 0.1 s and 3 periods).
    settle : bool, optional
        After the last slot, keep commanding the end pose until the arm stands there (within
        ``settle_tolerance``) or ``settle_timeout`` passes, then stop (default True). A servo
        lags its target: stopping at the last slot would leave the arm short by the lag.
    settle_tolerance : (float, float), optional
        Position (m) and rotation (rad) distance from the end pose that counts as arrived
        (default 0.5 mm, 0.005 rad).
    settle_timeout : float, optional
        Seconds to hold the end pose at most (default ten times the servo lag, at least 0.5).
    progress : callable, optional
        ``progress(fraction, t)`` called about every ``progress_every`` s of trajectory time
        (a progress bar). It runs inside the cycle: keep it cheap, no disk.
    progress_every : float, optional
        Seconds of trajectory time between progress calls (default 0.1).

    Raises
    ------
    MotionError
        The run would take more than :data:`MAX_SLOTS` cycles (its log is preallocated).
    ValueError
        A control rate, duration or settle timeout that is not a finite number in range.
    """

    def __init__(self, trajectory, robot, clock=None, *, log_path=None, csv_path=None,
                 move_to_start=False, start_tolerance=0.002, start_angle_tolerance=0.02,
                 approach_speed=None, approach_acceleration=None, margin=1.1, following="auto",
                 precheck=True, max_late=None, settle=True, settle_tolerance=(0.0005, 0.005), settle_timeout=None,
                 progress=None, progress_every=0.1):
        self.trajectory = trajectory
        self.robot = robot
        self.clock = RealClock() if clock is None else clock
        self.log_path, self.csv_path = log_path, csv_path
        self.move_to_start = bool(move_to_start)
        self.start_tolerance = float(start_tolerance)
        self.start_angle_tolerance = float(start_angle_tolerance)
        self.approach_speed, self.approach_acceleration = approach_speed, approach_acceleration
        self.precheck = bool(precheck)
        self.progress, self.progress_every = progress, float(progress_every)
        self.result = None

        self.config = trajectory.robot
        self.limits = getattr(trajectory, "limits", None) or self.config.limits
        self.rate_hz = float(getattr(robot, "rate_hz", None) or self.config.rate_hz)
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"control rate must be a finite number > 0 Hz, got {self.rate_hz!r}")
        self.period = 1.0 / self.rate_hz
        self.duration = float(trajectory.duration)
        if not (math.isfinite(self.duration) and self.duration >= 0.0):
            raise ValueError(f"trajectory duration must be a finite number >= 0, got {self.duration!r}")
        slots = self.duration / self.period
        if not slots < MAX_SLOTS:
            raise MotionError(
                f"the trajectory lasts {self.duration:.6g} s: {slots:.3g} cycles at {self.rate_hz:g} Hz, "
                f"more than one run can take ({MAX_SLOTS:.3g} cycles, {MAX_SLOTS / self.rate_hz / 3600:.3g} h "
                "at this rate): raise the program's limits or split it into shorter programs")
        # slots 0..N: the last samples t = duration exactly (the end pose, at rest)
        self.n_slots = int(math.ceil(slots - 1e-9)) + 1
        self._following = following
        self.following = self._auto_following() if following == "auto" else following
        self.margin = float(margin)
        self.max_late = max(0.1, 3.0 * self.period) if max_late is None else float(max_late)
        self.settle_tolerance = tuple(float(x) for x in settle_tolerance)
        if settle:
            timeout = max(0.5, 10.0 * self._servo_lag()) if settle_timeout is None else float(settle_timeout)
            if not (0.0 <= timeout / self.period < MAX_SLOTS):
                raise ValueError(f"settle_timeout must be a number of seconds >= 0 and below "
                                 f"{MAX_SLOTS / self.rate_hz:.3g} s, got {settle_timeout!r}")
            self.settle_slots = int(math.ceil(timeout / self.period))
        else:
            self.settle_slots = 0
        self.monitor = SafetyMonitor(self.config, self.limits, self.period, margin=margin,
                                     following=self.following)

    # -- preparation ------------------------------------------------------------------------------
    def _servo_lag(self):
        lag = getattr(self.robot, "lag", None)
        if lag is None:
            servo = getattr(self.config, "servo", {}) or {}
            la = getattr(self.trajectory, "lookahead_time", None) or servo.get("lookahead_time")
            g = getattr(self.trajectory, "gain", None) or servo.get("gain")
            lag = (la + 1.0 / g) if la and g else 0.2
        return float(lag)

    def _auto_following(self):
        lag = self._servo_lag()
        v = self.limits.max_speed or self.config.limits.max_speed
        w = self.limits.max_angular_speed or self.config.limits.max_angular_speed
        return (2.0 * v * lag + 0.01, 2.0 * w * lag + 0.05)

    def _prepare(self):
        traj = self.trajectory
        self._ev = traj.evaluator()
        _, R0 = traj.sample(0.0)
        self._R0 = np.asarray(R0, dtype=float)
        self._start = np.asarray(traj.start_pose(), dtype=float)
        self.log = RunLog(self.n_slots + self.settle_slots, self.period)
        self.log.meta.update(rate_hz=self.rate_hz, duration=self.duration, robot=self.config.name,
                             clock="virtual" if self.clock.virtual else "real", status="running",
                             error="")

    def _dry_run(self):
        """The cycle's sample -> project -> checks over every slot, with no robot."""
        ev, dt, T, N = self._ev, self.period, self.duration, self.n_slots - 1
        proj = so3.Projector(self._R0)
        mon = SafetyMonitor(self.config, self.limits, self.period, margin=self.margin, following=None,
                            stage="preflight (nothing sent)")
        mon.reset(self._start)
        for k in range(N + 1):
            t = k * dt if k < N else T
            f = ev(t)
            try:
                rv = proj.rotvec(f[3:])
            except RotationError as e:
                raise _bad_frame(k, t, f, e, stage=mon.stage) from e
            mon.check(k, t, f, rv[0], rv[1], rv[2])

    def _approach(self):
        """Start-pose check; with ``move_to_start`` a slow move there first."""
        robot = self.robot
        actual = np.asarray(robot.actual_pose(), dtype=float)
        d, a = pose_distance(actual, self._start)
        self.log.meta.update(start_distance=d, start_angle=a)
        if d <= self.start_tolerance and a <= self.start_angle_tolerance:
            return
        if not self.move_to_start:
            check_start_pose(actual, self._start, self.start_tolerance, self.start_angle_tolerance)
        if "move" not in getattr(robot, "capabilities", ()):
            raise SafetyError(f"the arm is {d * 1000:.1f} mm and {math.degrees(a):.2f} deg from the start "
                              f"pose and {type(robot).__name__} cannot make an approach move")
        lim = self.limits
        v = self.approach_speed or min(0.1, 0.25 * (lim.max_speed or 0.4))
        acc = self.approach_acceleration or min(0.5, 0.25 * (lim.max_acceleration or 2.0))
        robot.move_to([float(x) for x in self._start], v, acc)
        self.log.meta.update(moved_to_start=True)
        check_start_pose(robot.actual_pose(), self._start, self.start_tolerance, self.start_angle_tolerance)

    # -- the run ----------------------------------------------------------------------------------
    def run(self) -> RunResult:
        """Stream the whole trajectory; return a :class:`RunResult` (also ``self.result``).

        Raises
        ------
        SafetyError
            A limit violation (:class:`LimitViolation`, naming cycle, time, quantity, value,
            limit), the start-pose refusal, or a stop the arm reported.
        RobotError
            The link failed.
        KeyboardInterrupt
            Re-raised after the arm was stopped and the log written.
        """
        self._prepare()
        self._sent = 0
        self._wall = 0.0
        error = None
        status = "failed"
        try:
            bind = getattr(self.robot, "bind_clock", None)
            if bind is not None:
                bind(self.clock)
            la = getattr(self.trajectory, "lookahead_time", None)
            g = getattr(self.trajectory, "gain", None)
            if la is not None or g is not None:
                setter = getattr(self.robot, "set_servo_parameters", None)
                if setter is not None:
                    setter(lookahead_time=la, gain=g)
                    if self._following == "auto":      # the lag changed with the servo parameters
                        self.following = self._auto_following()
                        self.monitor.set_following(self.following)
                self.log.meta.update(servo_override=setter is not None)
            if self.precheck:
                self._dry_run()
            self._approach()
            self.robot.start_streaming()
            # No garbage-collector pauses in the cycle: it creates no reference cycles, so
            # reference counting frees everything; collect once before, re-enable after.
            gc.collect()
            gc_enabled = gc.isenabled()
            gc.disable()
            begin = getattr(self.clock, "begin", None)
            if begin is not None:
                begin()
            try:
                self._stream()
            finally:
                end = getattr(self.clock, "end", None)
                if end is not None:
                    end()
                if gc_enabled:
                    gc.enable()
                if getattr(self.clock, "priority_error", None):
                    self.log.meta.update(priority_error=self.clock.priority_error)
            status = "completed"
        except KeyboardInterrupt as e:
            error, status = e, "interrupted"
            raise
        except BaseException as e:
            error = e
            raise
        finally:
            self._finish(status, error)
        return self.result

    def _stream(self):
        ev = self._ev
        proj = so3.Projector(self._R0)
        rotvec = proj.rotvec
        mon = self.monitor
        mon.reset(self._start)
        check, follow = mon.check, mon.check_following
        if self.following is None:
            follow = None
        robot = self.robot
        servo, actual = robot.servo, robot.actual_pose
        clock = self.clock
        wait, now = clock.wait_until, clock.now
        perf = time.perf_counter
        dt, T, N = self.period, self.duration, self.n_slots - 1
        last = N + self.settle_slots          # slots past N hold the end pose until it is reached
        tol_p, tol_a = self.settle_tolerance
        max_late = self.max_late
        log = self.log
        Lslot, Lt, Lwall, Llate, Lcomp, Lbusy, Lcmd, Lact = (
            log.slot, log.t, log.wall, log.late, log.compute, log.busy, log.cmd, log.act)
        progress = self.progress
        pstep = max(1, int(round(self.progress_every / dt)))
        pnext = 0 if progress is not None else last + 2

        i = 0
        k = 0
        kprev = -1
        wall0 = perf()
        t0 = now()
        try:
            while k <= last:
                sched = t0 + k * dt
                wait(sched)
                w = now()
                late = w - sched
                if late >= dt:
                    if late > max_late:
                        # the stream was interrupted (a stalled link or host): stop, don't jump
                        raise LimitViolation(i, k * dt if k < N else T, "cycle wake-up delay", late, max_late, "s")
                    # overrun: jump to the slot we are in (never past the last one)
                    k = min(last if k >= N else N, k + int(late / dt + 1e-9))
                    sched = t0 + k * dt
                    late = w - sched
                c0 = perf()
                t = k * dt if k < N else T
                f = ev(t)
                try:
                    rv = rotvec(f[3:])
                except RotationError as e:
                    raise _bad_frame(i, t, f, e) from e
                q = check(i, t, f, rv[0], rv[1], rv[2], k - kprev)
                pose = (f[0], f[1], f[2], rv[0], rv[1], rv[2])
                c1 = perf()
                servo(pose)
                self._sent = i + 1
                a = actual()
                Lslot[i] = k
                Lt[i] = t
                Lwall[i] = w - t0
                Llate[i] = late
                Lcomp[i] = c1 - c0
                Lcmd[i] = pose
                Lact[i] = a
                if follow is not None:
                    follow(i, t, pose, q, Lact[i].tolist())
                Lbusy[i] = perf() - c0
                i += 1
                if k >= N:            # holding the end pose: has the arm arrived?
                    dist = pose_distance(a, pose)
                    if dist[0] <= tol_p and dist[1] <= tol_a:
                        self.log.meta.update(settled=True, settle_time=(k - N) * dt)
                        break
                kprev = k
                k += 1
                if k >= pnext:
                    progress(min(1.0, k / N) if N else 1.0, t)
                    pnext = k + pstep
            else:
                if self.settle_slots:
                    self.log.meta.update(settled=False, settle_time=self.settle_slots * dt,
                                         settle_distance=dist[0])
            if progress is not None:
                progress(1.0, T)              # the bar ends full even if skipping passed its slot
        finally:
            self._wall = perf() - wall0

    def _finish(self, status, error):
        """Stop the arm, then trim, summarize and save the log (every exit path)."""
        stop_error = interrupt = None
        for _ in range(2):
            try:
                self.robot.stop()
            except KeyboardInterrupt as e:   # Ctrl-C again while stopping: stop anyway, once more
                interrupt = e
                continue
            except Exception as e:   # a dead link cannot be stopped; the run's own error matters more
                stop_error = e
            break
        else:                        # interrupted twice: the stop did not complete
            stop_error = interrupt
        if interrupt is not None and error is None:
            status, error = "interrupted", interrupt
        log = self.log
        log.n = self._sent
        log.meta.update(status=status, error="" if error is None else f"{type(error).__name__}: {error}",
                        stop_error="" if stop_error is None else f"{type(stop_error).__name__}: {stop_error}",
                        wall_time=self._wall)
        try:
            if self.log_path is not None:
                log.save_npz(self.log_path)
            if self.csv_path is not None:
                log.save_csv(self.csv_path)
        finally:
            self.result = RunResult(status=status, error=error, log=log, timing=log.timing(),
                                    tracking=log.tracking(), wall_time=self._wall,
                                    duration=self.duration, virtual=bool(self.clock.virtual))
        if error is interrupt is not None:
            raise interrupt
        if stop_error is not None and error is None:
            raise stop_error


def _bad_frame(cycle, t, f, err, stage="safety"):
    """A frame the projector refused, as a :class:`LimitViolation` naming the component."""
    if not all(math.isfinite(v) for v in f):
        return non_finite(cycle, t, f, stage=stage)
    return LimitViolation(cycle, t, "pseudo frame", f"({err})", "near a proper rotation", stage=stage,
                          relation="is not")
