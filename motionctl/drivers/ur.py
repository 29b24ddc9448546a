"""Universal Robots arms over RTDE, through the ``ur_rtde`` client library.

``URRobot`` drives the arm with ``rtde_control.RTDEControlInterface`` (which uploads its control
script to the controller and passes commands through RTDE registers) and reads its state with
``rtde_receive.RTDEReceiveInterface``.

Streaming
    :meth:`URRobot.servo` is one ``servoL(pose, 0.5, 0.5, 1 / rate, lookahead_time, gain)``
    (the controller ignores servoL's speed and acceleration); ``lookahead_time`` and ``gain``
    come from the robot config's ``[servo]`` table unless overridden. Before each target the
    driver reads the last RTDE state (a few microseconds, no round trip): a lost socket or a
    state stream that stopped for ``stale_timeout`` s raises :class:`ConnectionLost`; safety
    status bit 7 / bit 2 raise :class:`EmergencyStop` / :class:`ProtectiveStop`.
Watchdog
    :meth:`URRobot.start_streaming` arms the controller's RTDE watchdog
    (``setWatchdog(watchdog_hz)``, default 5 Hz): if the stream falls silent for longer than
    ``1 / watchdog_hz`` s the controller stops the program and the arm, whatever happened to
    this process. Every servoL updates the watched register (``input_int_register_0``), so the
    stream kicks it implicitly; the blocking approach move kicks it while it waits. The watchdog
    cannot be disarmed, so :meth:`URRobot.stop` ends the control script after the servo stop
    when one is armed, and the next motion uploads a fresh one.
Errors
    No controller: :class:`RobotError` naming the host and each port tried (RTDE 30004,
    dashboard 29999, script 30003), found by a short connect probe before the client (whose own
    connect can block for minutes on an unreachable host) is constructed.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np

from ..errors import ConnectionLost, EmergencyStop, ProtectiveStop, RobotError
from .base import Robot

__all__ = ["URRobot", "PORTS"]

#: The ports ur_rtde uses (fixed in the client).
PORTS = {30004: "RTDE", 29999: "dashboard", 30003: "script"}

_OPTIONS = ("lookahead_time", "gain", "rate_hz", "watchdog_hz", "stale_timeout",
            "connect_timeout", "upper_range", "stop_deceleration", "move_timeout", "port")

# The receive recipe: only what the driver reads (the default one has 58 variables).
_RX_VARIABLES = ["timestamp", "actual_TCP_pose", "actual_TCP_speed", "actual_q", "target_TCP_pose",
                 "runtime_state", "robot_status_bits", "safety_status_bits", "robot_mode", "safety_mode"]

_BIT_PROTECTIVE, _BIT_EMERGENCY = 1 << 2, 1 << 7
_SERVO_SPEED = _SERVO_ACC = 0.5      # unused by the controller's servoj, but range-checked


def _float_option(options, key, default, lo=None, hi=None, positive=False):
    v = options.get(key, default)
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise RobotError(f"ur: option {key} must be a number, got {v!r}") from None
    if not math.isfinite(v) or (positive and v <= 0) or (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f" in [{lo:g}, {hi:g}]" if lo is not None and hi is not None else " > 0" if positive else ""
        raise RobotError(f"ur: option {key} must be a finite number{rng}, got {v!r}")
    return v


class URRobot(Robot):
    """A UR arm (CB3 or e-Series) through ``ur_rtde``.

    Parameters
    ----------
    config : RobotConfig
        Supplies ``rate_hz``, ``servo.lookahead_time`` / ``servo.gain`` and
        ``limits.max_acceleration`` (the servo stop's deceleration).
    host : str
        The controller's address (default ``127.0.0.1``).
    lookahead_time, gain : float, optional
        Override the config's servo parameters (servoL accepts [0.03, 0.2] s and [100, 2000]).
    rate_hz : float, optional
        Override the control rate (RTDE frequency and servo period).
    watchdog_hz : float, optional
        Minimum update rate the controller's watchdog enforces while streaming (default 5:
        0.2 s of silence stops the program, twice the stalls a loaded, non-real-time Linux box
        shows; 0 disables it).
    stale_timeout : float, optional
        Seconds without a new RTDE state before the link counts as lost (default 0.5; the
        client itself would wait 2.5 s).
    connect_timeout : float, optional
        Per-port probe timeout at connect, s (default 2).
    upper_range : bool, optional
        Use the upper RTDE register range (24-47), leaving 0-23 to other programs.
    stop_deceleration : float, optional
        Deceleration of :meth:`stop`, m/s^2 (default: the config's ``max_acceleration``).
    move_timeout : float, optional
        Extra seconds beyond the planned duration an approach move may take (default 5).
    port : int, optional
        Accepted only as 30004: the client's ports are fixed.

    Raises
    ------
    RobotError
        An unknown or out-of-range option.
    """

    capabilities = frozenset({"move", "freedrive"})

    def __init__(self, config, host="127.0.0.1", **options):
        unknown = sorted(set(options) - set(_OPTIONS))
        if unknown:
            raise RobotError(f"ur: unknown option(s) {', '.join(unknown)}; known: {', '.join(_OPTIONS)}")
        self.config = config
        self.host = str(host or "127.0.0.1")
        if options.get("port") not in (None, 30004):
            raise RobotError(f"ur: port {options['port']!r}: ur_rtde uses the fixed ports 30004 (RTDE), "
                             "29999 (dashboard) and 30003 (script); to run several controllers use "
                             "distinct addresses (127.0.0.2, 127.0.0.3, ...)")
        servo = getattr(config, "servo", {}) or {}
        rate = options.get("rate_hz") or config.rate_hz
        self.rate_hz = _float_option({"rate_hz": rate}, "rate_hz", rate, positive=True)
        self.lookahead_time = self.gain = None
        self.set_servo_parameters(options.get("lookahead_time") or servo.get("lookahead_time", 0.1),
                                  options.get("gain") or servo.get("gain", 300.0))
        self.watchdog_hz = _float_option(options, "watchdog_hz", 5.0, lo=0.0, hi=self.rate_hz)
        self.stale_timeout = _float_option(options, "stale_timeout", 0.5, positive=True)
        self.connect_timeout = _float_option(options, "connect_timeout", 2.0, positive=True)
        self.stop_deceleration = _float_option(options, "stop_deceleration",
                                               config.limits.max_acceleration, positive=True)
        self.move_timeout = _float_option(options, "move_timeout", 5.0, positive=True)
        self.upper_range = bool(options.get("upper_range", False))
        self._dt = 1.0 / self.rate_hz
        self._c = self._r = None
        self._streaming = False
        self._watchdog_armed = False
        self.in_freedrive = False
        self._last_ts = None
        self._last_change = 0.0

    # ------------------------------------------------------------------ configuration
    def set_servo_parameters(self, lookahead_time=None, gain=None) -> None:
        """Change servoL's ``lookahead_time`` (s) and ``gain``; ``None`` keeps one.

        The control loop calls this with a program's per-trajectory overrides.

        Raises
        ------
        RobotError
            Outside what servoL accepts: lookahead_time in [0.03, 0.2] s, gain in [100, 2000].
        """
        la = self.lookahead_time if lookahead_time is None else lookahead_time
        g = self.gain if gain is None else gain
        la = _float_option({"lookahead_time": la}, "lookahead_time", la, lo=0.03, hi=0.2)
        g = _float_option({"gain": g}, "gain", g, lo=100.0, hi=2000.0)
        self.lookahead_time, self.gain = la, g

    @property
    def lag(self) -> float:
        """Steady-state servo lag behind a ramp, s: ``lookahead_time + 1 / gain``."""
        return self.lookahead_time + 1.0 / self.gain

    # ------------------------------------------------------------------ link
    def _probe(self):
        """Connect-and-close each port with a timeout; RobotError listing the ones that fail."""
        failures = []
        for port, what in PORTS.items():
            try:
                with socket.create_connection((self.host, port), timeout=self.connect_timeout):
                    pass
            except socket.timeout:
                failures.append(f"{port} ({what}): no answer within {self.connect_timeout:g} s")
            except OSError as e:
                failures.append(f"{port} ({what}): {e.strerror or e}")
        if failures:
            raise RobotError(f"no UR controller answers at {self.host}: tried TCP ports "
                             f"{', '.join(failures)}. Is the controller on, the address right, "
                             "and (e-Series) remote control enabled?")

    def connect(self) -> None:
        """Connect the receive and control interfaces (the latter uploads its control script).

        Raises
        ------
        RobotError
            Nothing answers (host and ports named), or the client refuses (e.g. remote control
            disabled, the control script does not start).
        """
        if self._c is not None:
            return
        try:
            import rtde_control
            import rtde_receive
        except ImportError as e:  # pragma: no cover - ur_rtde is a dependency
            raise RobotError(f"ur: the ur_rtde package is needed for UR arms ({e}); pip install ur-rtde") from None
        self._probe()
        flags = rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT
        if self.upper_range:
            flags |= rtde_control.RTDEControlInterface.FLAG_UPPER_RANGE_REGISTERS
        try:
            self._r = rtde_receive.RTDEReceiveInterface(self.host, self.rate_hz, _RX_VARIABLES, False,
                                                        self.upper_range)
        except RuntimeError as e:
            raise RobotError(f"ur: RTDE receive interface to {self.host}:30004 failed: {e}") from None
        try:
            self._c = rtde_control.RTDEControlInterface(self.host, self.rate_hz, flags)
        except RuntimeError as e:
            detail = self._state_hint()
            self._disconnect_all()
            raise RobotError(f"ur: control interface to {self.host} failed: {e}{detail}") from None
        self._last_ts, self._last_change = None, time.monotonic()

    def _state_hint(self):
        try:
            bits = self._r.getSafetyStatusBits()
            if bits & _BIT_EMERGENCY:
                return " (the arm is in an emergency stop)"
            if bits & _BIT_PROTECTIVE:
                return " (the arm is in a protective stop)"
            mode = self._r.getRobotMode()
            if mode != 7:
                return f" (robot mode {mode}: power on and release the brakes first)"
        except Exception:
            pass
        return ""

    def _disconnect_all(self):
        # Dropping the last reference runs the clients' destructors, which disconnect (each
        # sleeps 0.5 s, holding the GIL); an explicit disconnect() first would only add its own
        # 0.5 s sleep. The methods reach the clients only through self, never through locals,
        # so a traceback the caller keeps cannot keep a closed client (and the controller's
        # input registers it holds) alive.
        self._c = self._r = None

    def close(self) -> None:
        """Leave freedrive, end the control script and disconnect (idempotent)."""
        if self._c is not None:
            try:
                if self._c.isConnected() and self._r is not None and self._r.isConnected():
                    if self.in_freedrive:
                        self._c.endTeachMode()
                    if self._c.isProgramRunning():
                        self._c.stopScript()
            except Exception:
                pass  # a dead link: nothing to end on the controller
        self.in_freedrive = False
        self._streaming = self._watchdog_armed = False
        self._disconnect_all()

    # ------------------------------------------------------------------ checks
    def _require(self):
        if self._c is None:
            raise RobotError("ur: not connected (call connect() or use the robot as a context manager)")

    def _check(self):
        """Raise if the link is down or stale, or the arm reports a safety stop."""
        if self._c is None:
            self._require()
        if not self._r.isConnected() or not self._c.isConnected():
            raise ConnectionLost(f"ur: lost the RTDE connection to the controller at {self.host}")
        now = time.monotonic()
        ts = self._r.getTimestamp()
        if ts != self._last_ts:
            self._last_ts, self._last_change = ts, now
        elif now - self._last_change > self.stale_timeout:
            raise ConnectionLost(f"ur: no state from the controller at {self.host} for "
                                 f"{now - self._last_change:.2f} s (it stopped answering)")
        bits = self._r.getSafetyStatusBits()
        if bits & _BIT_EMERGENCY:
            raise EmergencyStop(f"ur: the arm at {self.host} is in an emergency stop (safety status 0x{bits:x})")
        if bits & _BIT_PROTECTIVE:
            raise ProtectiveStop(f"ur: the arm at {self.host} is in a protective stop (safety status 0x{bits:x})")

    def _state_flows(self, timeout):
        """Whether a new controller state arrives within ``timeout`` s (normally one period)."""
        ts, end = self._r.getTimestamp(), time.monotonic() + timeout
        while self._r.getTimestamp() == ts:
            if time.monotonic() > end or not self._r.isConnected():
                return False
            time.sleep(0.0005)
        return True

    def _refused(self, what):
        """A command returned False: name the reason.

        The control and receive interfaces read separate RTDE streams, so the control side may
        see the program stop a tick before the receive side shows why: wait for two more states
        (at most 50 ms) before concluding.
        """
        self._check()
        ts, end = self._r.getTimestamp(), time.monotonic() + 0.05
        while (self._r.getTimestamp() < ts + 1.5 * self._dt and time.monotonic() < end
               and self._r.isConnected()):
            time.sleep(0.001)
        self._check()
        if not self._c.isProgramRunning():
            raise RobotError(f"ur: {what} refused: the control script is not running on the controller at "
                             f"{self.host} (stopped by the RTDE watchdog, the pendant or a fault)")
        raise RobotError(f"ur: {what} failed on the controller at {self.host}")

    def _ensure_program(self):
        """Upload the control script again if it is not running (after a watchdog stop, ...)."""
        if self._c.isProgramRunning():
            return
        self._watchdog_armed = False
        try:
            self._c.reuploadScript()
        except RuntimeError as e:
            raise RobotError(f"ur: cannot upload the control script to {self.host}: {e}") from None
        end = time.monotonic() + 5.0
        while not self._c.isProgramRunning():
            self._check()
            if time.monotonic() > end:
                raise RobotError(f"ur: the control script did not start on {self.host} within 5 s{self._state_hint()}")
            time.sleep(0.005)

    # ------------------------------------------------------------------ state
    def actual_pose(self) -> np.ndarray:
        """The measured TCP pose ``[x, y, z, rx, ry, rz]`` from the last RTDE state."""
        if self._r is None:
            self._require()
        if not self._r.isConnected() or not self._c.isConnected():
            raise ConnectionLost(f"ur: lost the RTDE connection to the controller at {self.host}")
        return np.array(self._r.getActualTCPPose())

    def safety_status_bits(self) -> int:
        """The controller's safety status bits (bit 2 protective stop, bit 7 emergency stop)."""
        self._require()
        return int(self._r.getSafetyStatusBits())

    def program_running(self) -> bool:
        """Whether the control script runs on the controller."""
        self._require()
        return bool(self._c.isProgramRunning())

    # ------------------------------------------------------------------ motion
    def start_streaming(self) -> None:
        """Make sure the control script runs and arm the watchdog.

        Raises
        ------
        RobotError
            In freedrive, or the script cannot be started; SafetyError / ConnectionLost as
            :meth:`servo`.
        """
        self._require()
        self._check()
        if self.in_freedrive:
            raise RobotError("ur: leave freedrive before streaming")
        self._ensure_program()
        if self.watchdog_hz > 0:
            if not self._c.setWatchdog(self.watchdog_hz):
                self._refused("setWatchdog")
            self._watchdog_armed = True
        self._streaming = True

    def servo(self, pose) -> None:
        """Send one servoL target ``[x, y, z, rx, ry, rz]`` (m, rotation vector); no waiting.

        Raises
        ------
        ConnectionLost
            Socket gone, or no new state for ``stale_timeout`` s.
        ProtectiveStop, EmergencyStop
            The arm reports a safety stop.
        RobotError
            The controller refused the target (its control script stopped).
        """
        self._check()
        target = pose.tolist() if hasattr(pose, "tolist") else list(pose)
        try:
            ok = self._c.servoL(target, _SERVO_SPEED, _SERVO_ACC, self._dt, self.lookahead_time, self.gain)
        except RuntimeError as e:
            self._check()
            raise RobotError(f"ur: servoL failed: {e}") from None
        if not ok:
            self._refused("servoL")

    def stop(self) -> None:
        """servoStop (decelerating at ``stop_deceleration``); then, if the watchdog is armed,
        end the control script so the idle arm does not trip it (the next motion re-uploads)."""
        if self._c is None or self._r is None:
            return
        if not (self._c.isConnected() and self._r.isConnected()):
            self._streaming = False
            raise ConnectionLost(f"ur: cannot stop: the connection to {self.host} is lost "
                                 "(the controller's watchdog stops the arm)")
        if not self._state_flows(self.stale_timeout):
            # servoStop waits for the script's answer: against a silent controller it would
            # block (for minutes, inside ur_rtde). The watchdog stops the arm on its own.
            self._streaming = False
            raise ConnectionLost(f"ur: cannot stop: no state from the controller at {self.host} for "
                                 f"{self.stale_timeout:.2f} s (the controller's watchdog stops the arm)")
        try:
            if self._c.isProgramRunning() and not self.in_freedrive:
                self._c.servoStop(self.stop_deceleration)
                if self._watchdog_armed:
                    self._c.stopScript()
                    self._watchdog_armed = False
        finally:
            self._streaming = False

    def move_to(self, pose, speed: float, acceleration: float) -> None:
        """Blocking linear move (moveL) to ``pose``, watched while it runs.

        The move is started asynchronously and polled every 10 ms, so a lost link, a safety
        stop or a move that overruns its planned duration by ``move_timeout`` s is raised at
        once instead of after the client's 300 s timeout.

        Raises
        ------
        RobotError
            Bad speed / acceleration, the move was refused or timed out; SafetyError /
            ConnectionLost as :meth:`servo`.
        """
        self._require()
        if not (0.0 < float(speed) <= 3.0 and 0.0 < float(acceleration) <= 150.0):
            raise RobotError(f"ur: move_to needs 0 < speed <= 3 m/s and 0 < acceleration <= 150 m/s^2, "
                             f"got {speed!r}, {acceleration!r}")
        if self.in_freedrive:
            raise RobotError("ur: leave freedrive before moving")
        target = [float(x) for x in (pose.tolist() if hasattr(pose, "tolist") else pose)]
        if len(target) != 6 or not all(math.isfinite(x) for x in target):
            raise RobotError(f"ur: move_to needs 6 finite numbers [x, y, z, rx, ry, rz], got {pose!r}")
        self._check()
        self._ensure_program()
        start = np.array(self._r.getActualTCPPose())
        dist = float(np.linalg.norm(np.array(target[:3]) - start[:3]))
        v, a = float(speed), float(acceleration)
        planned = dist / v + v / a if dist >= v * v / a else 2.0 * math.sqrt(dist / a)
        if not self._c.moveL(target, v, a, True):
            self._refused("moveL")
        deadline = time.monotonic() + planned + self.move_timeout
        while True:
            time.sleep(0.01)
            self._check()
            if self._watchdog_armed:
                self._c.kickWatchdog()
            if not self._c.getAsyncOperationProgressEx().isAsyncOperationRunning():
                break
            if not self._c.isProgramRunning():
                self._refused("moveL")
            if time.monotonic() > deadline:
                self._c.stopL(self.stop_deceleration)
                raise RobotError(f"ur: moveL to {target} did not finish within {planned + self.move_timeout:.1f} s")
        self._check()

    def freedrive(self, enable: bool) -> None:
        """Enter (teachMode) or leave (endTeachMode) freedrive.

        Raises
        ------
        RobotError
            The controller refused; SafetyError / ConnectionLost as :meth:`servo`.
        """
        self._require()
        if enable:
            self._check()
            if self._streaming:
                self.stop()
            if self._watchdog_armed:    # an armed watchdog would stop the idle program
                self._c.stopScript()
                self._watchdog_armed = False
            self._ensure_program()
            if not self._c.teachMode():
                self._refused("teachMode")
            self.in_freedrive = True
        else:
            if not self.in_freedrive:
                return
            self.in_freedrive = False
            if self._c.isConnected() and self._c.isProgramRunning():
                if not self._c.endTeachMode():
                    self._refused("endTeachMode")
