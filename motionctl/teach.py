"""Teaching: record key poses (or a dense demonstration) from an arm in freedrive.

``motionctl teach --robot ur --host H --out PROGRAM.toml`` calls :func:`teach`: the arm goes
into freedrive, a person guides it by hand, and the actual TCP pose is recorded

* at each Enter (key poses; ``q`` + Enter, end of input or Ctrl-C finishes), or
* every ``every`` seconds (timed key poses), or
* ``demo_rate`` times a second as a demonstration for the planner's approximate mode (the
  samples keep their time stamps).

Freedrive is left on every way out (finished, end of input, Ctrl-C, an arm fault), and the
program file is written atomically only when at least two poses were recorded, so an
interrupted session never leaves a half-written file.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from . import so3
from .errors import MotionError, ProgramError
from .program import ANGLE_UNITS, LENGTH_UNITS, Program, load_program

__all__ = ["teach", "DUPLICATE_POSITION", "DUPLICATE_ANGLE", "DEMO_POSITION_TOL", "DEMO_ANGLE_TOL"]

#: Key poses closer than this to the previous one (m, rad) are not recorded twice.
DUPLICATE_POSITION = 1e-4
DUPLICATE_ANGLE = 1e-3
#: Approximation tolerances written into a demonstration program (m, rad).
DEMO_POSITION_TOL = 0.001
DEMO_ANGLE_TOL = math.radians(0.5)

_QUIT = ("q", "quit", "exit")


def _units(units):
    """``("mm", "deg")``, ``{"length": "mm", "angle": "deg"}`` or ``"mm,deg"`` -> (length, angle)."""
    if units is None:
        return "m", "rad"
    if isinstance(units, str):
        parts = [u.strip() for u in units.split(",")]
    elif isinstance(units, dict):
        parts = [units.get("length", "m"), units.get("angle", "rad")]
    else:
        parts = list(units)
    if len(parts) != 2 or parts[0] not in LENGTH_UNITS or parts[1] not in ANGLE_UNITS:
        raise ProgramError(f"units must be a length ({' | '.join(LENGTH_UNITS)}) and an angle "
                           f"({' | '.join(ANGLE_UNITS)}), e.g. ('mm', 'deg'); got {units!r}")
    return parts[0], parts[1]


def _is_duplicate(pose, last):
    if last is None:
        return False
    if np.linalg.norm(pose[:3] - last[:3]) > DUPLICATE_POSITION:
        return False
    R0, R1 = so3.rotvec_to_matrix(last[3:]), so3.rotvec_to_matrix(pose[3:])
    return float(so3.angle_between(R0, R1)) <= DUPLICATE_ANGLE


def teach(robot, out_path, robot_name, every=None, demo_rate=None, input_fn=input,
          units=("m", "rad"), *, name=None, output=print, clock=time.monotonic):
    """Record poses from ``robot`` in freedrive and write them as a program file.

    Parameters
    ----------
    robot : Robot
        A connected driver with the ``"freedrive"`` capability.
    out_path : str or os.PathLike
        The program file to write (``.toml``), atomically.
    robot_name : str
        The robot config the program names (``"ur5e"``, or a path to a config file).
    every : float, optional
        Record a key pose every ``every`` seconds instead of at each Enter.
    demo_rate : float, optional
        Record a demonstration at ``demo_rate`` Hz: the program gets ``mode = "approximate"``,
        time stamps and default tolerances (1 mm, 0.5 degree).
    input_fn : callable
        Reads one line (``input``): Enter records (key mode), ``q`` finishes; ``EOFError`` and
        ``KeyboardInterrupt`` finish too.
    units : (str, str) or dict or str
        Length and angle units of the file (``("mm", "deg")``); poses are converted to them.
    name : str, optional
        The program's ``name``.
    output : callable
        Where progress messages go (``print``).
    clock : callable
        Seconds, monotonic (for timed and demonstration capture).

    Returns
    -------
    pathlib.Path
        The written file (it loads with :func:`motionctl.program.load_program`).

    Raises
    ------
    ProgramError
        Fewer than two poses recorded (nothing is written), or bad units / rates.
    RobotError, SafetyError
        The arm failed while teaching (freedrive is still left; nothing is written).
    """
    length_unit, angle_unit = _units(units)
    if every is not None and demo_rate is not None:
        raise ProgramError("choose timed key poses (every) or a demonstration (demo_rate), not both")
    for key, v in (("every", every), ("demo_rate", demo_rate)):
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ProgramError(f"{key} must be a positive number, got {v!r}")
    if "freedrive" not in getattr(robot, "capabilities", ()):
        raise MotionError(f"{type(robot).__name__} has no freedrive mode: it cannot be taught by hand")
    out_path = Path(out_path)
    if not out_path.parent.is_dir():
        raise ProgramError("the folder to write the program into does not exist", out_path)

    poses, times = [], []
    robot.freedrive(True)
    try:
        if every is None and demo_rate is None:
            _key_poses(robot, poses, input_fn, output)
        else:
            period = float(every) if every is not None else 1.0 / float(demo_rate)
            _timed(robot, poses, times, period, dense=demo_rate is not None, input_fn=input_fn,
                   output=output, clock=clock)
    finally:
        robot.freedrive(False)

    if len(poses) < 2:
        raise ProgramError(f"recorded {len(poses)} pose{'s' if len(poses) != 1 else ''}; a program needs "
                           "at least 2, nothing written", out_path)
    P = np.array(poses)
    # UR reports rotation angles in [0, pi]: near a half turn consecutive samples may flip
    # sign; keep the file's rotation vectors continuous (the same rotations).
    for i in range(1, len(P)):
        P[i, 3:] = so3.continuous_rotvec(P[i, 3:], P[i - 1, 3:])
    P[:, :3] /= LENGTH_UNITS[length_unit]
    P[:, 3:] /= ANGLE_UNITS[angle_unit]
    kw = dict(length_unit=length_unit, angle_unit=angle_unit)
    if name is not None:
        kw["name"] = str(name)
    if demo_rate is not None:
        kw.update(mode="approximate", position_tol=DEMO_POSITION_TOL / LENGTH_UNITS[length_unit],
                  angle_tol=DEMO_ANGLE_TOL / ANGLE_UNITS[angle_unit],
                  description=f"demonstration recorded at {float(demo_rate):g} Hz")
        t = np.array(times) - times[0]
    else:
        t = None
    prog = Program.from_poses(robot_name, P, None if t is None else t, **kw)
    prog.save(out_path)
    load_program(out_path)   # what the planner will read must validate
    output(f"wrote {len(P)} {'samples' if demo_rate is not None else 'key poses'} to {out_path}")
    return out_path


def _key_poses(robot, poses, input_fn, output):
    output("freedrive on: guide the arm, Enter records a pose, q + Enter (or Ctrl-D) finishes")
    last = None
    while True:
        try:
            line = input_fn(f"pose {len(poses) + 1}> ")
        except (EOFError, KeyboardInterrupt):
            output("")
            return
        if line is None or line.strip().lower() in _QUIT:
            return
        pose = np.asarray(robot.actual_pose(), dtype=float)
        if _is_duplicate(pose, last):
            output("  same pose as the last one: not recorded (move the arm first)")
            continue
        poses.append(pose)
        last = pose
        output(f"  recorded pose {len(poses)}: " + ", ".join(f"{v:.4f}" for v in pose))


def _timed(robot, poses, times, period, dense, input_fn, output, clock):
    """Sample every ``period`` s until the reader thread sees q / end of input (or Ctrl-C)."""
    done = threading.Event()
    failure = []

    def reader():
        try:
            while not done.is_set():
                line = input_fn("")
                if line is None or line.strip().lower() in _QUIT:
                    break
        except (EOFError, KeyboardInterrupt):
            pass
        except BaseException as e:  # report the reader's failure in the main thread
            failure.append(e)
        finally:
            done.set()

    what = f"a demonstration at {1.0 / period:g} Hz" if dense else f"a key pose every {period:g} s"
    output(f"freedrive on: guide the arm; recording {what}; q + Enter (or Ctrl-D) stops")
    th = threading.Thread(target=reader, name="teach-input", daemon=True)
    th.start()
    last = None
    t0 = clock()
    k = 0
    try:
        while not done.is_set():
            pose = np.asarray(robot.actual_pose(), dtype=float)
            now = clock()
            if dense or not _is_duplicate(pose, last):
                poses.append(pose)
                times.append(now)
                last = pose
                if not dense:
                    output(f"  recorded pose {len(poses)}: " + ", ".join(f"{v:.4f}" for v in pose))
            k += 1
            done.wait(max(0.0, t0 + k * period - clock()))
    except KeyboardInterrupt:
        output("")
    finally:
        done.set()
    if failure:
        raise failure[0]
    if dense:
        output(f"  recorded {len(poses)} samples over {times[-1] - times[0] if times else 0.0:.2f} s")
