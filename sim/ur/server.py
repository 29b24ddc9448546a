"""A simulated UR controller that the unmodified ``ur_rtde`` client accepts.

``python -m sim ur [--host 127.0.0.1] [--model ur5e] [--version 5.11.1.108318] [--allow-remote]``
serves, on one address, what a PolyScope controller serves to ``ur_rtde``:

* RTDE on 30004 (protocol 2): output recipes streamed exactly as asked, by name and in order,
  at the requested rate (500 Hz on e-Series, 125 Hz on CB3); input recipes numbered per
  connection from 1; any number of clients;
* the dashboard server on 29999 (:mod:`sim.ur.dashboard`);
* the script interface on 30003, which receives the client's control program; the program's
  behaviour is :mod:`sim.ur.script` and the arm it moves is :mod:`sim.ur.arm`.

In tests, use :class:`URSimulator` (a handle here, the controller in a child process: the
``ur_rtde`` constructors hold the GIL while they wait for replies)::

    with URSimulator("127.0.0.2") as sim:          # start() ... stop()
        rtde_c = rtde_control.RTDEControlInterface("127.0.0.2")
        ...
        sim.servo_targets()                         # every servoL/servoJ target, arrival time

Modelled besides motion: the RTDE I/O inputs (``RTDEIOInterface``: standard / configurable /
tool digital outputs in ``actual_digital_output_bits``, analog outputs as 0-10 V or 4-20 mA, the
speed slider as ``target_speed_fraction``, which time-scales moves), the TCP offset
(``setTcp``: poses, IK and moves are the TCP's), payload reports, dashboard programs (load /
play / pause / stop), straight-line custom scripts (:class:`sim.ur.script.OtherProgram`).
Not modelled, yet answered so every client call returns (see
:data:`sim.ur.script.NOT_SIMULATED`): force mode and F/T sensing, contact detection (never a
contact), jogging, servoC, direct torque and the dynamics queries (mass matrix, Jacobian, ...),
blends in paths (each waypoint is reached), gravity, joint torques (always zero: nothing
pushes), digital / analog inputs (constant 0), safety limits beyond the workspace box, the
reach and +-2 pi joints.

Threads: one I/O thread (a selector over all sockets: accepts, RTDE setup and input, dashboard,
script upload) and one control thread (every tick: watchdog, the control script, the arm, the
output streams). Both share the controller state under one lock; sockets are non-blocking, a
client too slow to read loses stream packets (never a partial one) instead of stalling the
controller.
"""

from __future__ import annotations

import argparse
import collections
from collections import deque
import ipaddress
import math
import os
import pickle
import queue
import re
import select
import selectors
import signal
import socket
import struct
import sys
import threading
import time

from motionctl.config import load_robot

from . import dashboard, rtde
from .arm import Arm, IKError
from .kinematics import URKinematics
from .script import ScriptError, URPProgram, parse_program

__all__ = ["URSimulator", "URController", "ServoTarget", "main", "RTDE_PORT", "DASHBOARD_PORT",
           "SCRIPT_PORT"]

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003

#: One servo command as it arrived on RTDE.
ServoTarget = collections.namedtuple(
    "ServoTarget", "t connection command pose speed acceleration time lookahead_time gain")

# runtime_state values
STOPPING, STOPPED, PLAYING, PAUSING, PAUSED = 0, 1, 2, 3, 4
_HISTORY_TICKS = 1000           # joint positions kept for get_actual_joint_positions_history
_TWO_PI = 2.0 * math.pi
_MAX_PENDING = 1 << 20          # bytes queued for a client that does not read: then drop it


def _parse_version(text):
    parts = str(text).split(".")
    if len(parts) != 4 or not all(p.isdigit() for p in parts):
        raise ValueError(f"controller version must look like 5.11.1.108318, got {text!r}")
    v = tuple(int(p) for p in parts)
    if v[0] not in (3, 5):
        raise ValueError(f"only PolyScope 3.x (CB3) and 5.x (e-Series) are simulated, got {text!r}")
    return v


def check_bind_address(host, allow_remote=False):
    """The IPv4 address to bind for ``host``.

    Raises
    ------
    ValueError
        ``host`` does not resolve, or is not a loopback address and ``allow_remote`` is False.
    """
    try:
        addr = socket.gethostbyname(host)
    except OSError as e:
        raise ValueError(f"cannot resolve host {host!r}: {e}") from None
    if not allow_remote and not ipaddress.ip_address(addr).is_loopback:
        raise ValueError(f"refusing to listen on {host} ({addr}): not a loopback address; "
                         "pass --allow-remote (allow_remote=True) to serve the network")
    return addr


class _Conn:
    """One client connection: socket, pending output, per-protocol state."""

    def __init__(self, sock, kind, cid, peer):
        self.sock, self.kind, self.id, self.peer = sock, kind, cid, peer
        self.lock = threading.Lock()
        self.pending = bytearray()
        self.closed = False
        self.dropped_packets = 0
        self.inbuf = bytearray()
        # RTDE
        self.framer = rtde.Framer()
        self.protocol = 1
        self.outputs = []          # [OutputRecipe, frequency / tick rate, source specs]
        self.inputs = {}           # id -> (InputRecipe, writes, is_servo_layout)
        self.next_input_id = 1
        self.next_output_id = 1
        self.started = False
        self.warned = set()        # keys of events already reported for this connection
        self.t_accept = time.monotonic()

    def send(self, data, droppable=False):
        """Queue ``data`` and write what the socket takes; a droppable packet is skipped whole
        while older bytes are still pending. Returns False once the connection is dead."""
        with self.lock:
            if self.closed:
                return False
            if self.pending:
                if droppable:
                    self.dropped_packets += 1
                    return self._flush()
                self.pending += data
                return self._flush()
            try:
                n = self.sock.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self.closed = True
                return False
            if n < len(data):
                self.pending += data[n:]
            return True

    def _flush(self):
        try:
            while self.pending:
                n = self.sock.send(self.pending)
                del self.pending[:n]
        except BlockingIOError:
            pass
        except OSError:
            self.closed = True
            return False
        if len(self.pending) > _MAX_PENDING:
            self.closed = True
            return False
        return True

    def flush(self):
        with self.lock:
            if self.pending and not self.closed:
                self._flush()


class URController:
    """The simulated controller itself, threads in this process (see the module docstring).

    :class:`URSimulator` runs one of these in a child process and forwards calls to it; use
    ``URController`` directly only where no ``ur_rtde`` client lives in the same process (the
    client's constructors hold the GIL while they wait for the controller's replies).

    Parameters
    ----------
    host : str
        Address to listen on (``127.0.0.1``, ``127.0.0.2``, ...).
    model : str
        Robot config name (``configs/robots/<model>.toml``): DH parameters and the workspace
        box used by ``isPoseWithinSafetyLimits``.
    version : str
        Controller version reported on RTDE and the dashboard; keep it below 5.23 (the client
        changes its register layout from 5.23 on). Default: 5.11.1.108318 for e-Series models,
        3.15.7.106331 for CB3 ones.
    allow_remote : bool
        Permit a non-loopback ``host``.
    q0 : sequence of 6 float, optional
        Initial joint angles (default: the upright home pose).
    serial_number : str
        Digits returned by ``get serial number``.
    remote_control : bool
        The answer to ``is in remote control`` (the client refuses to start when False).
    unlock_delay : float
        Seconds after a protective stop before ``unlock protective stop`` is accepted (5 on a
        real arm).
    spin : float
        Busy-wait margin before each tick, s: steadier stream timing for some CPU.
    ports : (int, int, int)
        RTDE, dashboard and script ports (the client's are fixed: 30004, 29999, 30003).

    Attributes
    ----------
    events : list of (float, str)
        What happened (program start / stop and why, faults, refused requests), with
        ``time.monotonic()`` stamps.
    """

    def __init__(self, host="127.0.0.1", model="ur5e", version=None, *, allow_remote=False,
                 q0=None, serial_number="20235500001", remote_control=True, unlock_delay=5.0,
                 spin=0.0002, ports=(RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT)):
        self.host = host
        self.address = check_bind_address(host, allow_remote)
        self.config = load_robot(model)
        self.model = str(model)
        if version is None:
            version = "5.11.1.108318" if self.model.lower().endswith("e") else "3.15.7.106331"
        self.version = _parse_version(version)
        self.version_string = ".".join(map(str, self.version))
        self.rate_hz = 500.0 if self.version[0] >= 5 else 125.0
        self.dt = 1.0 / self.rate_hz
        self.kinematics = URKinematics.from_config(self.config)
        if q0 is not None and (len(q0) != 6 or not all(math.isfinite(float(x)) for x in q0)):
            raise ValueError(f"q0 must be 6 finite joint angles (rad), got {q0!r}")
        self.arm = Arm(self.kinematics, self.dt, q0)
        self.serial_number = str(serial_number)
        if not self.serial_number.isdigit():
            raise ValueError(f"serial_number must be digits, got {serial_number!r}")
        self.remote_control = bool(remote_control)
        self.unlock_delay = float(unlock_delay)
        self.spin = float(spin)
        self.ports = tuple(ports)

        self._lock = threading.RLock()
        self.in_int = [0] * rtde.N_REGISTERS
        self.in_int_t = [0.0] * rtde.N_REGISTERS   # last update time of each input int register
        self.in_double = [0.0] * rtde.N_REGISTERS
        self.in_bits = [0, 0]
        self.out_int = [0] * rtde.N_REGISTERS
        self.out_double = [0.0] * rtde.N_REGISTERS
        self.program = None
        self.program_name = None
        self.paused = False        # dashboard pause: the program stays loaded, does not tick
        self.loaded_program = None # path of the URP the dashboard's ``load`` selected
        # I/O the RTDE inputs set (RTDEIOInterface), each a list the stream packs in place
        self._cells = {
            "actual_digital_output_bits": [0],      # bits 0-7 standard, 8-15 configurable, 16-17 tool
            "standard_analog_output0": [0.004], "standard_analog_output1": [0.004],  # A or V
            "analog_io_types": [0],                 # bits 2, 3: analog output 0, 1 is a voltage
            "target_speed_fraction": [1.0],         # the speed slider
            "payload": [0.0], "payload_cog": [0.0, 0.0, 0.0], "payload_inertia": [0.0] * 6,
        }
        self._q_hist = deque(maxlen=_HISTORY_TICKS + 1)
        self.reported = set()      # keys of "not simulated" notes already in the events
        self.robot_mode = 7        # RUNNING: powered, brakes released
        self.safety_mode = 1       # NORMAL
        self._protective_t = None
        self._watchdog = None      # (register index, min frequency)
        self.events = []
        self._record = []
        self._claims = {}          # input variable name -> connection id
        self._conns = {}
        self._rtde = []            # RTDE connections (the control thread streams to them)
        self._listeners = {}
        self._next_cid = 1
        self._tick = 0
        self.tick_overruns = 0
        self._watchdog_grace = 0
        self._stall_until = 0.0
        self._refuse_until = 0.0
        self._running = False
        self._threads = []
        self._calls = queue.SimpleQueue()
        self._sel = None
        self._wake_r = self._wake_w = None
        self._t0 = None

    # ====================================================================== lifecycle
    def start(self):
        """Bind the three ports and start the I/O and control threads.

        Raises
        ------
        OSError
            A port is taken (another simulator or controller on this address).
        """
        if self._running:
            return self
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        try:
            self._open_listeners()
        except OSError:
            self._close_all_sockets()
            raise
        self._running = True
        self._t0 = time.perf_counter()
        for target, name in ((self._io_loop, "io"), (self._control_loop, "control")):
            t = threading.Thread(target=target, name=f"ursim-{self.host}-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        self.event(f"controller {self.version_string} ({self.model}) listening on {self.address} "
                   f"ports {', '.join(map(str, self.ports))}")
        if self.version[0] == 5 and self.version[1] >= 23:
            self.event("warning: from PolyScope 5.23 on ur_rtde 1.6.5 changes its register layout "
                       "(upper-range registers break); report a version below 5.23")
        return self

    def stop(self, timeout=2.0):
        """Stop the threads and close every socket (bounded by ``timeout`` s per thread)."""
        if not self._running:
            return
        self._running = False
        self._wake()
        for t in self._threads:
            t.join(timeout)
        self._threads = []
        self._close_all_sockets()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
        return False

    def _open_listeners(self):
        for port, kind in zip(self.ports, ("rtde", "dashboard", "script")):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.address, port))
            except OSError as e:
                s.close()
                raise OSError(e.errno, f"cannot listen on {self.address}:{port} ({kind}): {e.strerror}") from None
            s.listen(16)
            s.setblocking(False)
            self._listeners[kind] = s
            self._sel.register(s, selectors.EVENT_READ, ("listen", kind))

    def _close_listeners(self):
        for s in self._listeners.values():
            try:
                self._sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        self._listeners = {}

    def _close_all_sockets(self):
        for c in list(self._conns.values()):
            self._close_conn(c, "simulator stopped")
        if self._sel is not None:
            self._close_listeners()
            try:
                self._sel.close()
            except Exception:
                pass
        for s in (self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._wake_r = self._wake_w = self._sel = None

    def _wake(self):
        try:
            if self._wake_w is not None:
                self._wake_w.send(b"x")
        except OSError:
            pass

    def _in_io(self, fn, wait=True, timeout=2.0):
        """Run ``fn`` on the I/O thread (which owns the selector); optionally wait for it."""
        if threading.current_thread() in self._threads[:1] or not self._running:
            fn()
            return
        done = threading.Event()

        def call():
            try:
                fn()
            finally:
                done.set()
        self._calls.put(call)
        self._wake()
        if wait and not done.wait(timeout):
            raise TimeoutError("simulator I/O thread did not respond")

    # ====================================================================== state queries
    def event(self, text):
        """Append to :attr:`events` (thread-safe)."""
        self.events.append((time.monotonic(), text))

    @property
    def runtime_state(self):
        """2 (PLAYING) while a program runs, 4 (PAUSED) while it is paused, else 1 (STOPPED)."""
        if self.program is None:
            return STOPPED
        return PAUSED if self.paused else PLAYING

    @property
    def program_running(self):
        """Whether a program runs (loaded and not paused)."""
        return self.program is not None and not self.paused

    @property
    def robot_status_bits(self):
        """Bit 0 power on, bit 1 program running."""
        bits = 1 if self.robot_mode in (4, 5, 7) else 0
        return bits | (2 if self.program_running else 0)

    @property
    def safety_status_bits(self):
        """Bit 0 normal mode, bit 2 protective stop, bits 6 + 7 (robot) emergency stop, bit 10
        stopped due to safety (with either stop)."""
        if self.safety_mode == 3:
            return (1 << 2) | (1 << 10)
        if self.safety_mode == 7:
            return (1 << 6) | (1 << 7) | (1 << 10)
        return 1

    @property
    def digital_outputs(self):
        """actual_digital_output_bits: bits 0-7 standard, 8-15 configurable, 16-17 tool."""
        return self._cells["actual_digital_output_bits"][0]

    @property
    def speed_slider(self):
        """The speed slider fraction (target_speed_fraction), 0..1."""
        return self._cells["target_speed_fraction"][0]

    @property
    def teach_mode(self):
        """Whether the arm is in freedrive (teach mode)."""
        return self.arm.mode == "teach"

    def actual_pose(self):
        """The actual TCP pose ``(x, y, z, rx, ry, rz)``."""
        with self._lock:
            return tuple(self.arm.pose)

    def actual_q(self):
        """The actual joint angles (rad)."""
        with self._lock:
            return tuple(self.arm.q)

    def arm_state(self):
        """Mode, joints, poses and speeds of the arm in one consistent snapshot (a dict)."""
        with self._lock:
            a = self.arm
            return {"mode": a.mode, "q": tuple(a.q), "qd": tuple(a.qd), "q_set": tuple(a.q_set),
                    "pose": tuple(a.pose), "pose_set": tuple(a.pose_set),
                    "tcp_speed": tuple(a.tcp_speed), "tick": self._tick,
                    "timestamp": self._tick * self.dt}

    def servo_targets(self):
        """Every servoL (24) / servoJ (11) command received, in arrival order.

        Returns
        -------
        list of ServoTarget
            ``t`` is the ``time.monotonic()`` of arrival; ``pose`` the 6 doubles exactly as
            sent (a pose for servoL, joint angles for servoJ).
        """
        with self._lock:
            rec = list(self._record)
        return [ServoTarget(t, c, cmd, v[0:6], v[6], v[7], v[8], v[9], v[10]) for t, c, cmd, v in rec]

    def clear_record(self):
        with self._lock:
            self._record.clear()

    def save_record(self, path):
        """Write the record to ``path`` (``.npz``: t, command, connection, targets (n, 11))."""
        import numpy as np
        rec = self.servo_targets()
        np.savez(path, t=np.array([r.t for r in rec]), command=np.array([r.command for r in rec]),
                 connection=np.array([r.connection for r in rec]),
                 targets=np.array([tuple(r.pose) + (r.speed, r.acceleration, r.time, r.lookahead_time,
                                                    r.gain) for r in rec]).reshape(-1, 11))
        return len(rec)

    def wait_for(self, predicate, timeout, interval=0.005):
        """Poll ``predicate()`` until it is true or ``timeout`` s pass; returns its last value."""
        end = time.monotonic() + timeout
        while True:
            v = predicate()
            if v or time.monotonic() >= end:
                return v
            time.sleep(interval)

    # ====================================================================== test hooks
    def hand_guide(self, pose, timeout=1.0):
        """Move the arm by hand to ``pose`` (only in freedrive) and wait until it is there.

        Raises
        ------
        RuntimeError
            Not in freedrive.
        IKError
            Out of reach.
        """
        with self._lock:
            self.arm.hand_guide(pose)
        if not self.wait_for(lambda: self.arm._hand is None, timeout):
            raise TimeoutError("the control thread did not apply the hand-guided pose")
        # one more tick so that the stream carries the new pose
        t = self._tick
        self.wait_for(lambda: self._tick > t + 1, timeout)

    def set_joint_positions(self, q):
        """Put the arm at joint angles ``q`` at rest (test setup; refused while a move runs)."""
        with self._lock:
            if self.arm.mode not in ("idle", "teach"):
                raise RuntimeError(f"cannot teleport the arm while it is in mode {self.arm.mode!r}")
            self.arm.set_joints(q)

    # ====================================================================== faults
    def protective_stop(self, reason="protective stop (injected)"):
        """Protective stop now: the arm brakes hard, the program stops, safety bit 2 is set."""
        with self._lock:
            if self.safety_mode == 3:
                return
            self.safety_mode = 3
            self._protective_t = time.monotonic()
            self.arm.stop(15.0, linear=False)
            self.event(f"protective stop: {reason}")
            self._end_program("protective stop", stop_arm=False)

    def emergency_stop(self):
        """Emergency stop now: the arm stops, the program stops, the arm powers off."""
        with self._lock:
            self.safety_mode = 7
            self.arm.stop(20.0, linear=False)
            self.event("emergency stop")
            self._end_program("emergency stop", stop_arm=False)
            self.robot_mode = 3

    def release_emergency_stop(self):
        """Release the emergency stop button (the arm stays powered off until power on)."""
        with self._lock:
            if self.safety_mode == 7:
                self.safety_mode = 1
                self.event("emergency stop released")

    def unlock_protective_stop(self):
        """The dashboard's ``unlock protective stop``; returns (ok, message)."""
        with self._lock:
            if self.safety_mode != 3:
                return True, ""
            if time.monotonic() - self._protective_t < self.unlock_delay:
                return False, (f"Cannot unlock protective stop until {self.unlock_delay:g}s after occurrence. "
                               "Always inspect cause of protective stop before unlocking")
            self.safety_mode = 1
            self.event("protective stop unlocked")
            return True, ""

    def drop_connections(self, refuse_for=0.0, wait=True):
        """Close every client connection at once; with ``refuse_for`` > 0 also stop listening for
        that many seconds (new connections are refused, as from a controller that went away)."""
        def do():
            for c in list(self._conns.values()):
                self._close_conn(c, "dropped (injected)")
            if refuse_for > 0:
                self._close_listeners()
                self._refuse_until = time.monotonic() + refuse_for
            self.event(f"all connections dropped (refusing new ones for {refuse_for:g} s)")
        self._in_io(do, wait=wait)

    def stop_answering(self, duration=None):
        """Stop reading and sending on every connection (sockets stay open) for ``duration`` s,
        or until :meth:`resume`. The controller itself keeps running (watchdog included)."""
        self._stall_until = math.inf if duration is None else time.monotonic() + float(duration)
        self.event("stopped answering" + ("" if duration is None else f" for {duration:g} s"))
        self._wake()

    def latency_spike(self, seconds):
        """One hiccup: nothing is read or sent for ``seconds``, then everything queued is
        processed in order and the stream resumes."""
        self.stop_answering(seconds)

    def resume(self):
        """End :meth:`stop_answering` early."""
        self._stall_until = 0.0
        self._wake()

    # ====================================================================== power / program
    def power_on(self):
        with self._lock:
            if self.safety_mode == 7:
                return False
            if self.robot_mode == 3:
                self.robot_mode = 5
            return True

    def power_off(self):
        with self._lock:
            self._end_program("power off")
            self.robot_mode = 3

    def brake_release(self):
        with self._lock:
            if self.robot_mode not in (5, 7) or self.safety_mode == 7:
                return False
            self.robot_mode = 7
            return True

    def stop_program(self, reason):
        with self._lock:
            self._end_program(reason)

    def load_program_file(self, path):
        """The dashboard's ``load``: select a program file for ``play``.

        There is no file system here: any path ending in ``.urp`` loads (as an empty program,
        one that runs until stopped and moves nothing). Returns whether it loaded.
        """
        path = str(path).strip()
        if not path.lower().endswith(".urp"):
            return False
        with self._lock:
            self.loaded_program = path
            self.event(f"program file {path!r} loaded")
        return True

    def play(self):
        """The dashboard's ``play``: resume a paused program, else start the loaded file (it
        replaces a running control script). Returns False when there is nothing to play or
        the arm cannot run (not powered with brakes released, or a safety stop)."""
        with self._lock:
            if self.robot_mode != 7 or self.safety_mode != 1:
                return False
            if self.program is not None and self.paused:
                self.paused = False
                self.event(f"program {self.program.name!r} resumed")
                return True
            if self.loaded_program is None:
                return False
            if self.program is not None and self.program.kind == "urp":
                return True                      # already playing
            prog = URPProgram(self.loaded_program)
            if self.program is not None:
                self._end_program(f"replaced by {prog.name!r} (dashboard play)")
            self.program, self.program_name, self.paused = prog, prog.name, False
            prog.start(self)
            return True

    def pause(self):
        """The dashboard's ``pause``: a running program stops ticking (runtime state PAUSED)
        and the arm stops along its path. Returns False when no program runs."""
        with self._lock:
            if self.program is None or self.paused:
                return False
            self.paused = True
            if self.arm.mode not in ("idle", "stopping", "teach"):
                self.arm.stop(4.0, linear=False)
            self.event(f"program {self.program.name!r} paused")
            return True

    def _end_program(self, reason, stop_arm=True):
        prog = self.program
        if prog is None:
            return
        prog.stop(self)
        self.program = None
        self.paused = False
        self._watchdog = None
        if self.arm.mode == "teach":
            self.arm.teach(False)
        elif stop_arm and self.arm.mode not in ("idle", "stopping"):
            self.arm.stop(4.0, linear=False)
        self.event(f"program {prog.name!r} stopped: {reason}")

    def _load_program(self, text):
        with self._lock:
            try:
                prog = parse_program(text)
            except ScriptError as e:
                self.event(f"program not started: {e}")
                return
            if getattr(prog, "secondary", False):
                # a secondary program runs beside the primary one (no motion): at once
                prog.start(self)
                try:
                    prog.tick(self)
                except ScriptError as e:
                    self.event(f"runtime error: {e}")
                self.event(f"secondary program {prog.name!r} done")
                return
            if self.program is not None:
                self._end_program(f"replaced by a new program ({prog.name!r})")
            if self.robot_mode != 7 or self.safety_mode != 1:
                self.event(f"program {prog.name!r} not started: robot mode {self.robot_mode}, "
                           f"safety mode {self.safety_mode}")
                return
            self.program = prog
            self.program_name = prog.name
            self.paused = False
            prog.start(self)

    # -- hooks the control script calls (under the lock, control thread) --------------------------
    def set_watchdog(self, register, min_frequency):
        if min_frequency > 0:
            self._watchdog = (register, float(min_frequency))
            self.in_int_t[register] = time.monotonic()
            self.event(f"rtde_set_watchdog(input_int_register_{register}, {min_frequency:g} Hz, stop)")
        else:
            self._watchdog = None

    def set_digital_out(self, bit, value):
        """A program's set_standard/configurable/tool_digital_out (bit 0-7, 8-15, 16-17)."""
        if not 0 <= bit < 18:
            raise ScriptError(f"digital output {bit} does not exist")
        cell = self._cells["actual_digital_output_bits"]
        cell[0] = (cell[0] | (1 << bit)) if value else (cell[0] & ~(1 << bit))

    def joint_history(self, steps):
        """The actual joints ``steps`` control ticks ago (0 = now; clamped to what is kept)."""
        h = self._q_hist
        if not h:
            return tuple(self.arm.q)
        k = min(max(int(steps), 0), len(h) - 1)
        return tuple(h[-1 - k])

    def set_payload(self, mass, cog=None, inertia=None):
        """set_payload / set_target_payload: reported on RTDE (payload, payload_cog, ...)."""
        c = self._cells
        c["payload"][0] = float(mass)
        if cog is not None:
            c["payload_cog"][:] = [float(x) for x in cog]
        if inertia is not None:
            c["payload_inertia"][:] = [float(x) for x in inertia]

    def pose_within_limits(self, pose):
        if not self.config.in_workspace(pose[:3]):
            return False
        try:
            self.arm.ik(pose)
        except IKError:
            return False
        return True

    def joints_within_limits(self, q):
        return all(abs(x) <= _TWO_PI for x in q)

    # ====================================================================== control thread
    def _control_loop(self):
        dt, spin = self.dt, self.spin
        perf = time.perf_counter
        t0 = self._t0
        k = 0
        while self._running:
            k += 1
            deadline = t0 + k * dt
            d = deadline - perf() - spin
            if d > 0:
                time.sleep(d)
            while perf() < deadline:
                pass
            late = int((perf() - t0) / dt) - k
            steps = 1
            if late > 0:
                # fell behind (a loaded machine): catch the arm up, send one packet
                self.tick_overruns += 1
                steps = min(late, 50) + 1
                k += late
            if steps > 1:
                # This process was not scheduled for a while: the clients' updates may be sitting
                # unread in the sockets. Let the I/O thread read them before the watchdog judges.
                self._watchdog_grace = k + 5
            try:
                packets = self._tick_once(k, steps)
            except Exception as e:  # never let one bad tick kill the controller
                self.event(f"internal error in control tick: {e!r}")
                packets = ()
            for conn, data in packets:
                if not conn.send(data, droppable=True):
                    self._in_io(lambda c=conn: self._close_conn(c, "send failed"), wait=False)

    def _tick_once(self, k, steps):
        now = time.monotonic()
        with self._lock:
            self._tick = k
            for _ in range(steps):
                wd = self._watchdog
                if (wd is not None and self.program is not None and k > self._watchdog_grace
                        and now - self.in_int_t[wd[0]] > 1.0 / wd[1]
                        # bytes waiting in a socket reached the controller (this process was
                        # slow), except during an injected stall: those are "in the network"
                        and (now < self._stall_until or not self._input_waiting())):
                    self.event(f"RTDE watchdog: input_int_register_{wd[0]} not updated for "
                               f"{now - self.in_int_t[wd[0]]:.3f} s (minimum {wd[1]:g} Hz): stopping the program")
                    self._end_program("RTDE input watchdog")
                prog = self.program
                if prog is not None and not self.paused:
                    try:
                        if not prog.tick(self):
                            self._end_program("program ended" if prog.kind != "rtde_control" else "stopScript")
                    except ScriptError as e:
                        self.event(f"runtime error: {e}")
                        self._end_program(f"runtime error: {e}")
                try:
                    self.arm.step()
                except IKError as e:
                    self.protective_stop(f"motion left the reachable workspace: {e}")
                self._q_hist.append(self.arm.q)   # the arm replaces its q list, never mutates it
            if now < self._stall_until:
                return ()
            if not self._rtde:
                return ()
            vals = self._values(k)
            packets = []
            for conn in self._rtde:
                if not conn.started or conn.closed:
                    continue
                for recipe, ratio, specs in conn.outputs:
                    if ratio == 1.0 or int(k * ratio) != int((k - 1) * ratio):
                        packets.append((conn, self._pack(recipe, specs, vals)))
            return packets

    def _input_waiting(self):
        """Whether a client's bytes sit unread in an RTDE socket."""
        socks = [c.sock for c in self._rtde if not c.closed]
        if not socks:
            return False
        try:
            return bool(select.select(socks, [], [], 0)[0])
        except (OSError, ValueError):
            return False

    def _values(self, k):
        arm = self.arm
        return {
            "timestamp": (k * self.dt,),
            "target_q": tuple(arm.q_set), "target_qd": tuple(arm.qd_set),
            "actual_q": tuple(arm.q), "actual_qd": tuple(arm.qd),
            "joint_control_output": tuple(arm.qd),
            "actual_TCP_pose": arm.pose, "actual_TCP_speed": arm.tcp_speed,
            "target_TCP_pose": arm.pose_set, "target_TCP_speed": arm.tcp_speed_set,
            "robot_mode": (self.robot_mode,), "safety_mode": (self.safety_mode,),
            "safety_status": (self.safety_mode,),
            "runtime_state": (self.runtime_state,),
            "robot_status_bits": (self.robot_status_bits,),
            "safety_status_bits": (self.safety_status_bits,),
            "speed_scaling": (1.0 if self.safety_mode == 1 else 0.0,),
            "elbow_position": (0.0, 0.0, 0.0),
        }

    _CONSTANTS = {
        "target_qdd": (0.0,) * 6, "target_current": (0.0,) * 6, "target_moment": (0.0,) * 6,
        "actual_current": (0.0,) * 6, "actual_current_window": (0.0,) * 6,
        "actual_current_as_torque": (0.0,) * 6, "actual_TCP_force": (0.0,) * 6,
        "actual_digital_input_bits": (0,), "joint_temperatures": (31.5,) * 6,
        "actual_execution_time": (0.35,), "joint_mode": (253,) * 6,
        "actual_tool_accelerometer": (0.0, 0.0, 9.81),
        "actual_momentum": (0.0,), "actual_main_voltage": (48.0,), "actual_robot_voltage": (48.0,),
        "actual_robot_current": (0.6,), "actual_joint_voltage": (47.5,) * 6,
        "elbow_velocity": (0.0, 0.0, 0.0),
        "standard_analog_input0": (0.0,), "standard_analog_input1": (0.0,), "io_current": (0.0,),
        "tool_mode": (0,), "tool_analog_input_types": (0,), "tool_analog_input0": (0.0,),
        "tool_analog_input1": (0.0,), "tool_output_voltage": (0,), "tool_output_current": (0.0,),
        "tool_temperature": (30.0,), "tcp_force_scalar": (0.0,), "output_bit_registers0_to_31": (0,),
        "output_bit_registers32_to_63": (0,), "script_control_line": (0,),
        "ft_raw_wrench": (0.0,) * 6,
        "joint_position_deviation_ratio": (0.0,), "collision_detection_ratio": (0.0,),
        "time_scale_source": (0,),
    }

    def _compile_sources(self, names):
        """Where each output variable's value comes from, resolved once per recipe."""
        specs = []
        for n in names:
            m = re.fullmatch(r"(output|input)_(int|double)_register_(\d+)", n)
            if m:
                reg = {("output", "int"): self.out_int, ("output", "double"): self.out_double,
                       ("input", "int"): self.in_int, ("input", "double"): self.in_double}[m.group(1), m.group(2)]
                specs.append((1, reg, int(m.group(3))))
            elif n in self._cells:        # changed in place by RTDE inputs and the script
                specs.append((2, self._cells[n], None))
            elif n in self._CONSTANTS:
                specs.append((2, self._CONSTANTS[n], None))
            elif n in ("input_bit_registers0_to_31", "input_bit_registers32_to_63"):
                specs.append((3, self.in_bits, 0 if n.endswith("31") else 1))
            elif n.startswith(("output_bit_register_", "input_bit_register_")):
                specs.append((2, (False,), None))
            else:
                specs.append((0, n, None))
        return specs

    @staticmethod
    def _pack(recipe, specs, vals):
        args = list(recipe._head)
        for kind, a, b in specs:
            if kind == 0:
                args.extend(vals[a])
            elif kind == 1:
                args.append(a[b])
            elif kind == 2:
                args.extend(a)
            else:
                args.append(a[b])
        return recipe.struct.pack(*args)

    # ====================================================================== I/O thread
    def _io_loop(self):
        sel = self._sel
        while self._running:
            while True:
                try:
                    fn = self._calls.get_nowait()
                except queue.Empty:
                    break
                fn()
            now = time.monotonic()
            if self._refuse_until and now >= self._refuse_until:
                self._refuse_until = 0.0
                try:
                    self._open_listeners()
                    self.event("listening again")
                except OSError as e:
                    self.event(f"cannot listen again: {e}")
            if now < self._stall_until:
                # stalled: read nothing (clients' bytes queue up in the kernel)
                self._wake_r_drain()
                time.sleep(min(0.01, self._stall_until - now))
                continue
            timeout = 0.05 if self._refuse_until else 0.25
            for key, _ in sel.select(timeout):
                what, arg = key.data
                if what == "wake":
                    self._wake_r_drain()
                elif what == "listen":
                    self._accept(key.fileobj, arg)
                else:
                    self._readable(arg)
            for c in self._rtde:
                if c.pending:
                    c.flush()
        for c in list(self._conns.values()):
            self._close_conn(c, "simulator stopped")

    def _wake_r_drain(self):
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def _accept(self, lsock, kind):
        try:
            sock, peer = lsock.accept()
        except (BlockingIOError, OSError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn = _Conn(sock, kind, self._next_cid, peer)
        self._next_cid += 1
        self._conns[conn.id] = conn
        self._sel.register(sock, selectors.EVENT_READ, ("conn", conn))
        if kind == "rtde":
            self._rtde = self._rtde + [conn]
        elif kind == "dashboard":
            conn.send((dashboard.BANNER + "\n").encode())

    def _close_conn(self, conn, reason):
        if self._conns.pop(conn.id, None) is None:
            return
        with conn.lock:
            conn.closed = True
        try:
            if self._sel is not None:
                self._sel.unregister(conn.sock)
        except (KeyError, ValueError):
            pass
        try:
            # read what the client sent: closing with unread bytes would send a reset instead
            # of a clean end of stream (ur_rtde's receive thread aborts the process on a reset
            # while it sends its pause request)
            while conn.sock.recv(65536):
                pass
        except OSError:
            pass
        try:
            conn.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        conn.sock.close()
        if conn.kind == "rtde":
            self._rtde = [c for c in self._rtde if c is not conn]
            with self._lock:
                for name in [n for n, cid in self._claims.items() if cid == conn.id]:
                    del self._claims[name]
        if conn.kind == "script" and conn.inbuf.strip():
            self.event(f"script connection closed with an incomplete program ({len(conn.inbuf)} bytes)")

    def _readable(self, conn):
        try:
            data = conn.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._close_conn(conn, "closed by client")
            return
        try:
            if conn.kind == "rtde":
                for kind, payload in conn.framer.feed(data):
                    self._rtde_message(conn, kind, payload)
            elif conn.kind == "dashboard":
                self._dashboard_data(conn, data)
            else:
                self._script_data(conn, data)
        except (rtde.ProtocolError, struct.error, UnicodeDecodeError) as e:
            self.event(f"{conn.kind} connection {conn.id}: protocol error: {e}; closing it")
            self._close_conn(conn, "protocol error")

    # -- dashboard ------------------------------------------------------------------------------
    def _dashboard_data(self, conn, data):
        conn.inbuf += data
        while b"\n" in conn.inbuf:
            line, _, rest = bytes(conn.inbuf).partition(b"\n")
            conn.inbuf = bytearray(rest)
            reply, close = dashboard.handle(self, line.decode("utf-8", "replace"))
            conn.send((reply + "\n").encode())
            if close:
                self._close_conn(conn, "quit")
                return

    # -- script interface ---------------------------------------------------------------------------
    _PROGRAM_END = re.compile(rb"^end[ \t]*\r?$", re.M)
    # first statement (after blank and comment lines) is not a def / sec
    _BARE = re.compile(rb"\A(?:[ \t]*(?:#[^\n]*)?\r?\n)*[ \t]*(?!def\s|sec\s|#)[^\s]")

    def _script_data(self, conn, data):
        conn.inbuf += data
        if self._BARE.match(conn.inbuf) and b"\n" in conn.inbuf:
            # statements without def / sec: a controller runs what arrived as a program
            end = conn.inbuf.rfind(b"\n") + 1
            text = bytes(conn.inbuf[:end]).decode("utf-8", "replace")
            del conn.inbuf[:end]
            self._load_program(text)
            return
        while True:
            m = self._PROGRAM_END.search(conn.inbuf)
            if m is None:
                return
            end = m.end()
            nl = conn.inbuf.find(b"\n", end)
            end = nl + 1 if nl >= 0 else end
            text = bytes(conn.inbuf[:end]).decode("utf-8", "replace")
            del conn.inbuf[:end]
            if text.strip():
                self._load_program(text)

    # -- RTDE -----------------------------------------------------------------------------------
    def _rtde_message(self, conn, kind, payload):
        if kind == rtde.DATA_PACKAGE:
            self._rtde_input(conn, payload)
        elif kind == rtde.REQUEST_PROTOCOL_VERSION:
            (v,) = struct.unpack(">H", payload[:2])
            ok = v in (1, 2)
            if ok:
                conn.protocol = v
            conn.send(rtde.frame(kind, struct.pack(">B", 1 if ok else 0)))
        elif kind == rtde.GET_URCONTROL_VERSION:
            conn.send(rtde.frame(kind, struct.pack(">IIII", *self.version)))
        elif kind == rtde.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(conn, payload)
        elif kind == rtde.CONTROL_PACKAGE_SETUP_INPUTS:
            self._setup_inputs(conn, payload)
        elif kind == rtde.CONTROL_PACKAGE_START:
            conn.started = True
            conn.send(rtde.frame(kind, b"\x01"))
        elif kind == rtde.CONTROL_PACKAGE_PAUSE:
            conn.started = False
            conn.send(rtde.frame(kind, b"\x01"))
        elif kind == rtde.TEXT_MESSAGE:
            pass
        else:
            self.event(f"rtde connection {conn.id}: unknown message type {kind}")

    def _setup_outputs(self, conn, payload):
        if conn.protocol >= 2:
            (freq,) = struct.unpack(">d", payload[:8])
            names = rtde.split_names(payload[8:])
        else:
            freq, names = self.rate_hz, rtde.split_names(payload)
        types = [rtde.output_type(n, self.version) or "NOT_FOUND" for n in names]
        if "NOT_FOUND" in types or not names or not (math.isfinite(freq) and freq > 0):
            if names and "NOT_FOUND" not in types:
                self.event(f"rtde connection {conn.id}: output frequency {freq} Hz refused")
            conn.send(rtde.frame(rtde.CONTROL_PACKAGE_SETUP_OUTPUTS, b"\x00" + ",".join(types).encode()))
            return
        if freq > self.rate_hz:
            self.event(f"rtde connection {conn.id}: output frequency {freq:g} Hz above the controller's "
                       f"{self.rate_hz:g} Hz: streaming at {self.rate_hz:g} Hz")
            freq = self.rate_hz
        rid = conn.next_output_id
        conn.next_output_id += 1
        recipe = rtde.OutputRecipe(rid, names, freq, self.version)
        with self._lock:
            # sent on tick k when floor(k f / rate) steps: exactly f per second on average
            conn.outputs.append((recipe, freq / self.rate_hz, self._compile_sources(names)))
        conn.send(rtde.frame(rtde.CONTROL_PACKAGE_SETUP_OUTPUTS, bytes([rid]) + ",".join(types).encode()))

    def _setup_inputs(self, conn, payload):
        names = rtde.split_names(payload)
        with self._lock:
            types = []
            for n in names:
                t = rtde.input_type(n)
                if t is None:
                    t = "NOT_FOUND"
                elif self._claims.get(n, conn.id) != conn.id:
                    t = "IN_USE"
                types.append(t)
            if not names or "NOT_FOUND" in types or "IN_USE" in types:
                conn.send(rtde.frame(rtde.CONTROL_PACKAGE_SETUP_INPUTS, b"\x00" + ",".join(types).encode()))
                return
            for n in names:
                self._claims[n] = conn.id
        rid = conn.next_input_id
        conn.next_input_id += 1
        recipe = rtde.InputRecipe(rid, names)
        writes = []
        for n, pos, cnt in recipe.fields:
            m = re.fullmatch(r"input_(int|double)_register_(\d+)", n)
            if m:
                writes.append((0 if m.group(1) == "int" else 1, int(m.group(2)), pos))
            elif n in ("input_bit_registers0_to_31", "input_bit_registers32_to_63"):
                writes.append((2, 0 if n.endswith("31") else 1, pos))
        # the control client's servo layout: command register, then >= 11 doubles
        servo = (len(names) >= 12 and names[0] in ("input_int_register_0", "input_int_register_24")
                 and all(t == "DOUBLE" for t in recipe.types[1:12]))
        conn.inputs[rid] = (recipe, tuple(writes), servo, _io_writes(recipe))
        conn.send(rtde.frame(rtde.CONTROL_PACKAGE_SETUP_INPUTS, bytes([rid]) + ",".join(recipe.types).encode()))

    def _rtde_input(self, conn, payload):
        if not payload:
            raise rtde.ProtocolError("empty data package")
        entry = conn.inputs.get(payload[0])
        if entry is None:
            self._warn_once(conn, ("recipe", payload[0]),
                            f"rtde connection {conn.id}: data for unknown input recipe {payload[0]} ignored")
            return
        recipe, writes, servo, io = entry
        body = payload[1:]
        if len(body) != recipe.struct.size:
            if len(body) < recipe.struct.size:
                self._warn_once(conn, ("short", recipe.id),
                                f"rtde connection {conn.id}: input recipe {recipe.id} needs "
                                f"{recipe.struct.size} bytes, got {len(body)}: ignored")
                return
            self._warn_once(conn, ("long", recipe.id),
                            f"rtde connection {conn.id}: input recipe {recipe.id} got {len(body)} bytes for "
                            f"{recipe.struct.size}: the rest ignored (as ur_rtde's extra values)")
        vals = recipe.unpack(body)
        now = time.monotonic()
        with self._lock:
            if io:
                self._apply_io(io, vals)
            ii, iit, dd = self.in_int, self.in_int_t, self.in_double
            for kind, idx, pos in writes:
                if kind == 0:
                    ii[idx] = vals[pos]
                    iit[idx] = now
                elif kind == 1:
                    dd[idx] = vals[pos]
                else:
                    self.in_bits[idx] = vals[pos]
            if servo and (vals[0] == 24 or vals[0] == 11):
                self._record.append((now, conn.id, vals[0], vals[1:12]))

    def _warn_once(self, conn, key, text):
        if key not in conn.warned:
            conn.warned.add(key)
            self.event(text)

    def _apply_io(self, io, vals):
        """Standard / configurable / tool digital outputs, analog outputs and the speed slider
        from one input package (masks select what changes; under the lock)."""
        c = self._cells
        for what, a, b, extra in io:
            if what == "digital":
                shift, width = extra
                m = vals[a] & ((1 << width) - 1)
                if m:
                    bits = c["actual_digital_output_bits"]
                    bits[0] = (bits[0] & ~(m << shift)) | ((vals[b] & m) << shift)
            elif what == "slider":
                f = vals[b]
                if vals[a] == 1 and math.isfinite(f):
                    f = min(max(f, 0.0), 1.0)
                    c["target_speed_fraction"][0] = f
                    self.arm.time_scale = f
            else:                                  # analog: a = mask, b = type, extra = values
                m, kinds = vals[a], vals[b]
                for k in (0, 1):
                    if not (m >> k) & 1 or not math.isfinite(vals[extra[k]]):
                        continue
                    ratio = min(max(vals[extra[k]], 0.0), 1.0)
                    voltage = (kinds >> k) & 1
                    types = c["analog_io_types"]
                    types[0] = (types[0] & ~(4 << k)) | ((4 << k) if voltage else 0)
                    # 0-10 V, or 4-20 mA reported in A
                    c[f"standard_analog_output{k}"][0] = 10.0 * ratio if voltage else 0.004 + 0.016 * ratio


def _io_writes(recipe):
    """What an input recipe sets besides registers: ``(kind, index, index, extra)`` into the
    unpacked values, for :meth:`URController._apply_io` (empty for the control client's)."""
    at = {n: pos for n, pos, _cnt in recipe.fields}
    io = []
    for prefix, shift, width in (("standard", 0, 8), ("configurable", 8, 8), ("tool", 16, 2)):
        mask, value = f"{prefix}_digital_output_mask", f"{prefix}_digital_output"
        if mask in at and value in at:
            io.append(("digital", at[mask], at[value], (shift, width)))
    if "speed_slider_mask" in at and "speed_slider_fraction" in at:
        io.append(("slider", at["speed_slider_mask"], at["speed_slider_fraction"], None))
    names = ("standard_analog_output_mask", "standard_analog_output_type",
             "standard_analog_output_0", "standard_analog_output_1")
    if all(n in at for n in names):
        io.append(("analog", at[names[0]], at[names[1]], (at[names[2]], at[names[3]])))
    return tuple(io)


# ========================================================================== the test handle

def _send_frame(f, obj):
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(struct.pack(">I", len(data)) + data)
    f.flush()


def _read_exact(fd, n, deadline):
    buf = bytearray()
    while len(buf) < n:
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            raise TimeoutError
        r, _, _ = select.select([fd], [], [], left)
        if not r:
            raise TimeoutError
        chunk = os.read(fd, n - len(buf))
        if not chunk:
            raise EOFError
        buf += chunk
    return bytes(buf)


def _recv_frame(fd, timeout=None):
    deadline = None if timeout is None else time.monotonic() + timeout
    (n,) = struct.unpack(">I", _read_exact(fd, 4, deadline))
    return pickle.loads(_read_exact(fd, n, deadline))


def serve_stdio():
    """Child-process entry (``python -m sim.ur.child``): read the controller's keyword
    arguments, then calls, as length-prefixed pickles on stdin; answer on stdout."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent stops us (Ctrl-C reaches both)
    fin, fout = sys.stdin.buffer.fileno(), sys.stdout.buffer
    sys.stdout = sys.stderr                         # stray prints must not corrupt the channel
    try:
        kwargs = _recv_frame(fin)
        core = URController(**kwargs).start()
    except Exception as e:  # report why (port taken, bad model) instead of dying silently
        _send_frame(fout, ("err", _picklable(e)))
        return 1
    _send_frame(fout, ("ok", core.address))
    try:
        while True:
            try:
                msg = _recv_frame(fin)
            except (EOFError, OSError):
                break
            if msg is None:
                break
            name, args, kw = msg
            try:
                attr = getattr(core, name)
                result = attr(*args, **kw) if callable(attr) else attr
                _send_frame(fout, ("ok", result))
            except Exception as e:
                _send_frame(fout, ("err", _picklable(e)))
    finally:
        core.stop()
    try:
        _send_frame(fout, ("stopped", None))
    except OSError:
        pass
    return 0


def _picklable(e):
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:
        return RuntimeError(f"{type(e).__name__}: {e}")


class URSimulator:
    """A simulated UR controller for tests: a handle in this process, the controller in a
    child process.

    The ``ur_rtde`` constructors hold the Python GIL while they wait for the controller, so a
    controller made of Python threads in the same process could never answer them; the
    controller (:class:`URController`) therefore runs in its own process
    (``python -m sim.ur.child``), and this handle forwards every query, test hook and fault to
    it over the child's stdin / stdout (each call bounded by ``call_timeout``). Arrival times in the record are ``time.monotonic()`` of the child, the
    same clock as this process's.

    Parameters
    ----------
    host, model, version, allow_remote, q0, serial_number, remote_control, unlock_delay, spin
        As :class:`URController`.
    call_timeout : float
        Seconds to wait for the controller process to answer one call.

    Examples
    --------
    >>> with URSimulator("127.0.0.2") as sim:                    # doctest: +SKIP
    ...     rtde_c = rtde_control.RTDEControlInterface("127.0.0.2")
    ...     sim.protective_stop()
    """

    def __init__(self, host="127.0.0.1", model="ur5e", version=None, *, call_timeout=10.0, **kwargs):
        check_bind_address(host, kwargs.get("allow_remote", False))
        load_robot(model)                 # an unknown model fails here, not in the child
        if version is not None:
            _parse_version(version)
        self.host = host
        self._kwargs = dict(host=host, model=model, version=version, **kwargs)
        self.call_timeout = float(call_timeout)
        self._proc = None
        self._plock = threading.Lock()

    def start(self, timeout=30.0):
        """Start the controller process and wait until it listens.

        Raises
        ------
        OSError
            A port is taken (re-raised from the child); ``RuntimeError`` if the process does
            not come up within ``timeout`` s.
        """
        if self._proc is not None:
            return self
        import subprocess
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        proc = subprocess.Popen([sys.executable, "-m", "sim.ur.child"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, env=env, cwd=root)
        try:
            _send_frame(proc.stdin, self._kwargs)
            status, value = _recv_frame(proc.stdout.fileno(), timeout)
        except (TimeoutError, EOFError, OSError) as e:
            proc.kill()
            proc.wait(5.0)
            raise RuntimeError(f"simulated controller on {self.host} did not start "
                               f"({type(e).__name__}, exit code {proc.returncode})") from None
        if status != "ok":
            proc.wait(5.0)
            raise value
        self._proc = proc
        self.address = value
        return self

    def stop(self, timeout=5.0):
        """Stop the controller process (bounded wait; killed if it does not exit)."""
        proc = self._proc
        if proc is None:
            return
        self._proc = None
        with self._plock:
            try:
                _send_frame(proc.stdin, None)
                end = time.monotonic() + timeout
                while _recv_frame(proc.stdout.fileno(), max(0.01, end - time.monotonic()))[0] != "stopped":
                    pass
            except (OSError, EOFError, TimeoutError, ValueError):
                pass
        try:
            proc.wait(timeout)
        except Exception:
            proc.kill()
            proc.wait(2.0)
        for f in (proc.stdin, proc.stdout):
            try:
                f.close()
            except OSError:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
        return False

    @property
    def alive(self):
        """Whether the controller process runs."""
        return self._proc is not None and self._proc.poll() is None

    def _call(self, name, *args, **kw):
        proc = self._proc
        if proc is None:
            raise RuntimeError("the simulator is not running (call start())")
        with self._plock:
            try:
                _send_frame(proc.stdin, (name, args, kw))
                status, value = _recv_frame(proc.stdout.fileno(), self.call_timeout)
            except TimeoutError:
                raise TimeoutError(f"simulated controller did not answer {name}() within "
                                   f"{self.call_timeout:g} s") from None
            except (EOFError, OSError):
                raise RuntimeError(f"simulated controller process on {self.host} is gone "
                                   f"(exit code {proc.poll()})") from None
        if status == "err":
            raise value
        return value

    # -- state --------------------------------------------------------------------------------
    @property
    def events(self):
        """Controller events: list of (time.monotonic(), text)."""
        return self._call("events")

    def event_texts(self):
        return [t for _, t in self.events]

    runtime_state = property(lambda self: self._call("runtime_state"),
                             doc="2 (PLAYING) while a program runs, else 1 (STOPPED).")
    robot_status_bits = property(lambda self: self._call("robot_status_bits"))
    safety_status_bits = property(lambda self: self._call("safety_status_bits"))
    safety_mode = property(lambda self: self._call("safety_mode"))
    robot_mode = property(lambda self: self._call("robot_mode"))
    program_running = property(lambda self: self._call("program_running"))
    teach_mode = property(lambda self: self._call("teach_mode"))
    paused = property(lambda self: self._call("paused"), doc="Whether the dashboard paused the program.")
    loaded_program = property(lambda self: self._call("loaded_program"),
                              doc="The program file the dashboard loaded (a path), or None.")
    digital_outputs = property(lambda self: self._call("digital_outputs"),
                               doc="actual_digital_output_bits (standard 0-7, configurable 8-15, tool 16-17).")
    speed_slider = property(lambda self: self._call("speed_slider"), doc="The speed slider fraction.")

    def actual_pose(self):
        """The actual TCP pose (x, y, z, rx, ry, rz)."""
        return self._call("actual_pose")

    def actual_q(self):
        return self._call("actual_q")

    def arm_state(self):
        """Mode, joints, poses and speeds of the arm in one consistent snapshot (a dict)."""
        return self._call("arm_state")

    def servo_targets(self):
        """Every servoL / servoJ command received, in arrival order (list of ServoTarget)."""
        return self._call("servo_targets")

    def clear_record(self):
        return self._call("clear_record")

    def wait_for(self, predicate, timeout, interval=0.01):
        """Poll ``predicate()`` (here, in the test) until true or ``timeout`` s; its last value."""
        end = time.monotonic() + timeout
        while True:
            v = predicate()
            if v or time.monotonic() >= end:
                return v
            time.sleep(interval)

    # -- test hooks and faults ----------------------------------------------------------------
    def hand_guide(self, pose):
        """Freedrive only: move the arm by hand to ``pose`` (returns once the stream shows it)."""
        return self._call("hand_guide", tuple(map(float, pose)))

    def set_joint_positions(self, q):
        return self._call("set_joint_positions", tuple(map(float, q)))

    def protective_stop(self, reason="protective stop (injected)"):
        return self._call("protective_stop", reason)

    def emergency_stop(self):
        return self._call("emergency_stop")

    def release_emergency_stop(self):
        return self._call("release_emergency_stop")

    def unlock_protective_stop(self):
        return self._call("unlock_protective_stop")

    def drop_connections(self, refuse_for=0.0):
        return self._call("drop_connections", refuse_for)

    def stop_answering(self, duration=None):
        return self._call("stop_answering", duration)

    def latency_spike(self, seconds):
        return self._call("latency_spike", seconds)

    def resume(self):
        return self._call("resume")


# ========================================================================== command line

def main(argv=None) -> int:
    """``python -m sim ur ...``: run a simulated controller until interrupted."""
    ap = argparse.ArgumentParser(prog="python -m sim ur",
                                 description="Simulated UR controller for the ur_rtde client: RTDE "
                                             "30004, dashboard 29999, script 30003.")
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; "
                    "run several on 127.0.0.2, 127.0.0.3, ...)")
    ap.add_argument("--model", default="ur5e", help="robot config name (default ur5e)")
    ap.add_argument("--version", default=None, help="controller version to report (default "
                    "5.11.1.108318 for e-Series, 3.15.7.106331 for CB3); keep it below 5.23")
    ap.add_argument("--allow-remote", action="store_true", help="permit a non-loopback --host")
    ap.add_argument("--unlock-delay", type=float, default=5.0,
                    help="seconds before a protective stop can be unlocked (default 5, as a real arm)")
    ap.add_argument("--quiet", action="store_true", help="do not print controller events")
    args = ap.parse_args(argv)
    try:
        sim = URController(args.host, args.model, args.version, allow_remote=args.allow_remote,
                           unlock_delay=args.unlock_delay)
    except Exception as e:  # a bad argument: say which, exit 2
        print(f"python -m sim ur: {e}", file=sys.stderr)
        return 2
    try:
        sim.start()
    except OSError as e:
        print(f"python -m sim ur: {e}", file=sys.stderr)
        return 1
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()
    # SIGINT too: a shell starts background jobs with SIGINT ignored, and Ctrl-C must still work
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    printed = 0
    print(f"simulated {sim.model} controller {sim.version_string} on {sim.address}: RTDE {RTDE_PORT}, "
          f"dashboard {DASHBOARD_PORT}, script {SCRIPT_PORT} (Ctrl-C to stop)", flush=True)
    try:
        while not stop.wait(0.2):
            if not args.quiet:
                new = sim.events[printed:]
                printed += len(new)
                for _t, text in new:
                    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sim.stop()
    print("stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
