"""A simulated myCobot 280 on a pseudo-terminal: ``python -m sim mycobot``.

The device opens a pty pair, sets it raw, and speaks the serial protocol of
``docs/mycobot-protocol.md`` on the master side, so any client that opens the slave path (the
vendor's ``pymycobot.MyCobot280(path)``, or our driver) cannot tell it from the arm's USB port.

What it does
------------
- Acknowledges every command it knows, as the arm does: one status byte (``FE FE 03 25 01 FA``
  for SEND_COORDS), ``1``/``0`` for the ``is_*`` queries, the pose for GET_COORDS. Unknown
  commands (and IS_IN_POSITION for joint angles, as joints are not modelled) get no reply, and
  are listed in :attr:`MyCobotDevice.unknown`.
- Moves toward the target at the commanded speed. Model (simple on purpose): the position goes
  along a straight line at ``speed / 100 * max_linear`` mm/s, the orientation along the
  shortest arc at ``speed / 100 * max_angular`` deg/s, independently; each arrives exactly.
  No joints, no inverse kinematics, no acceleration; mode 0 (joint path) moves like mode 1.
- Fresh mode: ``1`` = the newest SEND_COORDS replaces the target (streaming); ``0`` (the
  default) = targets queue up and are reached one after the other.
- Pause freezes the motion (``is_moving`` answers 0, ``is_paused`` 1), resume continues it, stop
  drops the target and the queue. Power off / release servos stop the motion and make motion
  commands acknowledged but ignored until power on / focus; while released, :meth:`push` moves
  the arm "by hand" (for teaching tests).
- Records every frame received (:attr:`received`) and every pose commanded (:meth:`poses`).

Faults on request (:meth:`mute`, :attr:`garbage`, :attr:`reply_delay`, :attr:`no_pose`,
:meth:`close_port`): drop replies, put random bytes before each reply, answer late, answer
GET_COORDS without a pose, or close the port under the client's feet (its next read or write
fails with EIO).
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import sys
import threading
import time
import tty

import numpy as np

from motionctl import so3
from motionctl.drivers import mycobot_codec as codec
from motionctl.drivers.mycobot_codec import Cmd
from motionctl.euler import matrix_to_rpy, rpy_to_matrix

__all__ = ["MyCobotDevice", "main", "HOME"]

#: Start pose (mm, deg): in the 280's box, tool pointing down.
HOME = (150.0, 0.0, 200.0, -180.0, 0.0, -90.0)
#: Speed 100 in the model: mm/s and deg/s (the robot config's 0.1 m/s and ~1.5 rad/s).
MAX_LINEAR = 100.0
MAX_ANGULAR = 90.0
#: is_in_position tolerance: mm and degrees.
POS_TOL = 0.5
ANG_TOL = 0.5


class MyCobotDevice:
    """The emulated arm; usable in-process (tests) or from :func:`main`.

    Parameters
    ----------
    coords : sequence of 6 float
        Initial pose, mm and degrees.
    fresh_mode : {0, 1}
        Initial command mode.
    max_linear, max_angular : float
        Speeds at speed byte 100, mm/s and deg/s.
    powered : bool
        Whether servo power is on at start.
    seed : int
        Seed for the garbage bytes.
    tick : float
        Motion update / poll period, s.

    Use as ``with MyCobotDevice() as dev: ... dev.path ...`` or ``start()`` / ``close()``.
    """

    def __init__(self, coords=HOME, fresh_mode=0, max_linear=MAX_LINEAR, max_angular=MAX_ANGULAR,
                 powered=True, seed=0, tick=0.002):
        c = np.asarray(coords, dtype=float)
        if c.shape != (6,) or not np.all(np.isfinite(c)):
            raise ValueError(f"coords must be 6 finite numbers (mm, deg), got {coords!r}")
        for name, v in (("max_linear", max_linear), ("max_angular", max_angular), ("tick", tick)):
            if not (np.isfinite(v) and v > 0):      # 0 or NaN: an arm that never arrives
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        self._lock = threading.RLock()
        self._pos = np.array(coords[:3], dtype=float)
        self._R = rpy_to_matrix(np.radians(coords[3:]))
        self._rpy = np.array(coords[3:], dtype=float)
        self.fresh_mode = int(fresh_mode)
        self.max_linear = float(max_linear)
        self.max_angular = float(max_angular)
        self.powered = bool(powered)
        self.released = False
        self.paused = False
        self._target = None                 # (pos, R, rpy, speed)
        self._queue = []
        self.tick = float(tick)
        self._rng = np.random.default_rng(seed)
        #: Random bytes written before every reply (fault: line noise).
        self.garbage = 0
        #: Seconds every reply is held back (fault: a slow arm); 0 = immediate.
        self.reply_delay = 0.0
        #: Fault: GET_COORDS answered with no data (an arm that cannot compute its pose).
        self.no_pose = False
        self._mute = 0
        self._pending = []                  # (due time, bytes)
        #: Every frame received: list of (monotonic time, codec.Frame).
        self.received = []
        #: Frames of commands the device does not know (no reply was sent).
        self.unknown = []
        #: Count of replies written.
        self.replies = 0
        self._decoder = codec.Decoder("request", strict=False)
        self._master = self._slave = None
        self.path = None
        self._thread = None
        self._running = threading.Event()
        self._closed = threading.Event()

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> str:
        """Open the pty pair, start serving; return the device path for clients."""
        if self._thread is not None:
            return self.path
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        self._running.set()
        self._thread = threading.Thread(target=self._serve, name="mycobot-sim", daemon=True)
        self._thread.start()
        return self.path

    def close(self) -> None:
        """Stop serving and close the pty (idempotent)."""
        self._running.clear()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close_fds()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close_port(self) -> None:
        """Fault: close the port now, as if the USB cable were pulled."""
        self._running.clear()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close_fds()

    def _close_fds(self):
        with self._lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = None
            self._closed.set()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    # -- faults and observation -----------------------------------------------------------------
    def mute(self, count=-1) -> None:
        """Fault: send no reply to the next ``count`` commands (``-1``: until ``mute(0)``)."""
        with self._lock:
            self._mute = int(count)

    def poses(self) -> list:
        """Device integers of every SEND_COORDS received, in order."""
        with self._lock:
            return [f.value["ints"] for _, f in self.received if f.cmd == Cmd.SEND_COORDS]

    def commands(self) -> list:
        """Command bytes of every frame received, in order."""
        with self._lock:
            return [f.cmd for _, f in self.received]

    def clear_record(self) -> None:
        with self._lock:
            self.received.clear()
            self.unknown.clear()

    @property
    def coords(self) -> tuple:
        """Current pose, mm and degrees."""
        with self._lock:
            return tuple(self._pos.tolist()) + tuple(self._rpy.tolist())

    @property
    def moving(self) -> bool:
        with self._lock:
            return self._target is not None and not self.paused

    def push(self, coords) -> None:
        """Move the arm by hand to ``coords`` (mm, deg); only while the servos are released."""
        with self._lock:
            if not self.released:
                raise RuntimeError("the arm can be moved by hand only while its servos are released")
            self._set_pose(np.asarray(coords[:3], float), rpy_to_matrix(np.radians(coords[3:])),
                           np.asarray(coords[3:], float))

    def wait_idle(self, timeout: float) -> bool:
        """Wait until the arm stops moving (or ``timeout`` s); return whether it did."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if not self.moving:
                return True
            time.sleep(0.005)
        return not self.moving

    # -- serving --------------------------------------------------------------------------------
    def _serve(self):
        last = time.monotonic()
        while self._running.is_set():
            master = self._master
            if master is None:
                break
            try:
                r, _, _ = select.select([master], [], [], self.tick)
            except (OSError, ValueError):
                break
            now = time.monotonic()
            with self._lock:
                self._advance(now - last)
                last = now
                if r:
                    try:
                        chunk = os.read(master, 4096)
                    except BlockingIOError:
                        chunk = b""
                    except OSError:
                        # EIO: no client has the slave open right now; keep serving
                        chunk = b""
                        time.sleep(self.tick)
                    for out in self._process(chunk, now):
                        self._pending.append((now + self.reply_delay, out))
                self._flush(now)

    def _process(self, chunk, now):
        """Decode ``chunk``, record and apply each request; the replies to send (faults applied)."""
        replies = []
        for f in self._decoder.feed(chunk):
            self.received.append((now, f))
            out = self._handle(f)
            if out is None:
                continue
            if self._mute:
                if self._mute > 0:
                    self._mute -= 1
                continue
            if self.garbage:
                out = self._rng.integers(0, 256, self.garbage, dtype=np.uint8).tobytes() + out
            replies.append(out)
        return replies

    # -- in-process use (no pty, no thread): deterministic model tests ---------------------------
    def feed(self, data: bytes) -> bytes:
        """Hand request bytes to a device that is NOT started; return its reply bytes."""
        if self._thread is not None:
            raise RuntimeError("feed() is for a device that is not serving a pty")
        with self._lock:
            return b"".join(self._process(data, time.monotonic()))

    def advance(self, dt: float) -> None:
        """Run the motion model for ``dt`` seconds (device not started)."""
        if self._thread is not None:
            raise RuntimeError("advance() is for a device that is not serving a pty")
        with self._lock:
            self._advance(float(dt))

    def _flush(self, now):
        keep = []
        for due, data in self._pending:
            if due > now:
                keep.append((due, data))
                continue
            try:
                os.write(self._master, data)
                self.replies += 1
            except BlockingIOError:
                pass            # the client does not read: the reply is lost, as on a wire
            except OSError:
                pass
        self._pending = keep

    # -- protocol -------------------------------------------------------------------------------
    def _handle(self, f):
        """Apply one request; return the reply bytes, or None for no reply."""
        c = f.cmd
        if not isinstance(c, Cmd):
            self.unknown.append(f)
            return None
        if c == Cmd.SEND_COORDS:
            v = f.value
            if self.powered and not self.released:
                self._command(np.array(v["coords"], float), max(1, min(100, v["speed"])))
            return codec.status_reply(c, 1)
        if c == Cmd.GET_COORDS:
            if self.no_pose:
                return codec.reply(c)
            ints = [int(np.clip(n, -32768, 32767)) for n in
                    (np.round(np.concatenate([self._pos * 10.0, self._rpy * 100.0])))]
            return codec.coords_reply(ints)
        if c == Cmd.IS_IN_POSITION:
            v = f.value
            if v["flag"] != 1:
                self.unknown.append(f)       # joint angles are not modelled
                return None
            want = np.array(v["coords"], float)
            R = rpy_to_matrix(np.radians(want[3:]))
            ok = (np.linalg.norm(want[:3] - self._pos) <= POS_TOL
                  and np.degrees(so3.angle_between(R, self._R)) <= ANG_TOL)
            return codec.status_reply(c, int(ok))
        if c == Cmd.IS_MOVING:
            return codec.status_reply(c, int(self._target is not None and not self.paused))
        if c == Cmd.IS_POWER_ON:
            return codec.status_reply(c, int(self.powered))
        if c == Cmd.IS_PAUSED:
            return codec.status_reply(c, int(self.paused))
        if c == Cmd.GET_FRESH_MODE:
            return codec.status_reply(c, self.fresh_mode)
        if c == Cmd.SET_FRESH_MODE:
            self.fresh_mode = 1 if f.value else 0
            if self.fresh_mode:
                self._queue.clear()
            return codec.status_reply(c, 1)
        if c == Cmd.POWER_ON:
            self.powered, self.released = True, False
            return codec.status_reply(c, 1)
        if c == Cmd.POWER_OFF:
            self.powered = False
            self._halt()
            return codec.status_reply(c, 1)
        if c == Cmd.RELEASE_ALL_SERVOS:
            self.released = True
            self._halt()
            return codec.status_reply(c, 1)
        if c == Cmd.FOCUS_SERVO:
            if f.value == 0:
                self.released = False
            return codec.status_reply(c, 1)
        if c == Cmd.PAUSE:
            self.paused = True
            return codec.status_reply(c, 1)
        if c == Cmd.RESUME:
            self.paused = False
            return codec.status_reply(c, 1)
        if c == Cmd.STOP:
            self._halt()
            return codec.status_reply(c, 1)
        self.unknown.append(f)
        return None

    def _halt(self):
        self._target = None
        self._queue.clear()
        self.paused = False

    def _command(self, coords, speed):
        tgt = (coords[:3].copy(), rpy_to_matrix(np.radians(coords[3:])), coords[3:].copy(), speed)
        if self.fresh_mode:
            self._queue.clear()
            self._target = tgt
        elif self._target is None:
            self._target = tgt
        else:
            self._queue.append(tgt)

    def _set_pose(self, pos, R, rpy):
        self._pos, self._R, self._rpy = pos, R, rpy

    def _advance(self, dt):
        """Move toward the target for ``dt`` seconds (the model in the module docstring)."""
        while self._target is not None and not self.paused and dt > 0:
            pos, R, rpy, speed = self._target
            v = speed / 100.0 * self.max_linear
            w = np.radians(speed / 100.0 * self.max_angular)
            d = pos - self._pos
            dist = float(np.linalg.norm(d))
            ang = float(so3.angle_between(self._R, R))
            t_need = max(dist / v, ang / w)
            if t_need <= dt + 1e-9:          # 1 ns: float residue of earlier steps
                self._set_pose(pos.copy(), R, rpy.copy())
                dt -= t_need
                self._target = self._queue.pop(0) if self._queue else None
                continue
            new_pos = self._pos + d * min(1.0, v * dt / dist) if dist > 0 else self._pos
            new_R = so3.geodesic(self._R, R, min(1.0, w * dt / ang)) if ang > 0 else self._R
            new_rpy = np.degrees(matrix_to_rpy(new_R, np.radians(self._rpy)))
            self._set_pose(new_pos, new_R, new_rpy)
            dt = 0.0


def main(argv=None) -> int:
    """``python -m sim mycobot``: print the device path, serve until interrupted."""
    p = argparse.ArgumentParser(prog="python -m sim mycobot",
                                description="Simulated myCobot 280 on a pseudo-terminal.")
    p.add_argument("--fresh-mode", type=int, choices=(0, 1), default=0,
                   help="initial command mode: 1 latest wins, 0 queue (default 0)")
    p.add_argument("--coords", type=float, nargs=6, default=HOME, metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
                   help="start pose, mm and degrees")
    p.add_argument("--max-linear", type=float, default=MAX_LINEAR, help="mm/s at speed 100")
    p.add_argument("--max-angular", type=float, default=MAX_ANGULAR, help="deg/s at speed 100")
    p.add_argument("--garbage", type=int, default=0, help="fault: random bytes before each reply")
    p.add_argument("--reply-delay", type=float, default=0.0, help="fault: hold each reply back, s")
    p.add_argument("--mute", action="store_true", help="fault: never reply")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    if not (np.isfinite(a.reply_delay) and a.reply_delay < 3600):
        p.error(f"--reply-delay must be a finite number of seconds, got {a.reply_delay!r}")
    try:
        dev = MyCobotDevice(coords=a.coords, fresh_mode=a.fresh_mode, max_linear=a.max_linear,
                            max_angular=a.max_angular, seed=a.seed)
    except ValueError as e:
        p.error(str(e))
    dev.garbage = max(0, a.garbage)
    dev.reply_delay = max(0.0, a.reply_delay)
    if a.mute:
        dev.mute(-1)
    stop = threading.Event()

    def _quit(signum, frame):
        stop.set()

    old = {sig: signal.signal(sig, _quit) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        dev.start()
        print(dev.path, flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        dev.close()
        print(f"mycobot sim: {len(dev.received)} frames received, {dev.replies} replies sent",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
