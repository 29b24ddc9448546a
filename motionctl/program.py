"""Taught programs: TOML files of key poses, validated on load, saved atomically.

A program names its robot, its units, the spline degree and mode, optional limits and servo
overrides, and its waypoints. Example (all keys shown; see ``configs/programs/``)::

    name = "pick and place"                     # optional
    description = "..."                         # optional
    robot = "ur5e"                              # a name in configs/robots/, or a path to a .toml
                                                # (relative paths: to the program file's folder)
    units = { length = "m", angle = "rad" }     # required: length m | mm, angle rad | deg
    degree = 5                                  # 3 | 5 (default 5)
    mode = "interpolate"                        # interpolate | approximate (default interpolate)
    spacing = "chord"                           # chord | centripetal, when there are no times
    position_tol = 0.001                        # approximate only: max position error (length)
    angle_tol = 0.5                             # approximate only: max rotation error (angle)

    [limits]                                    # optional, each optional; tightened by the robot's
    max_speed = 0.5                             # length / s
    max_acceleration = 1.0                      # length / s^2
    max_angular_speed = 1.0                     # angle / s
    max_angular_acceleration = 4.0              # angle / s^2

    [servo]                                     # optional per-program servo overrides
    lookahead_time = 0.1                        # s
    gain = 300.0

    [[waypoints]]                               # at least two; exactly one pose form each
    pose = [0.4, -0.2, 0.3, 0.0, 3.14159, 0.0]  # UR form: x, y, z, rotation vector (angle units)
    time = 0.0                                  # optional, s; all waypoints or none
    [[waypoints]]
    position = [0.4, 0.2, 0.3]
    quaternion = [0.0, 1.0, 0.0, 0.0]           # (w, x, y, z), norm 1 within QUAT_NORM_TOL
    [[waypoints]]
    position = [0.4, 0.2, 0.2]
    x_axis = [1.0, 0.0, 0.0]                    # the paper's form: the frame's axes in the base
    y_axis = [0.0, -1.0, 0.0]                   # frame, orthonormal within AXES_TOL and
    z_axis = [0.0, 0.0, -1.0]                   # right-handed

Numbers are kept as written (in the file's units) so that ``load_program(p.save(path))``
reproduces the program exactly; SI values (m, rad, s) are derived on construction.
"""

from __future__ import annotations

import difflib
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import so3
from .config import Limits, RobotConfig, load_robot, read_toml
from .errors import ProgramError, RotationError

__all__ = ["Program", "Waypoint", "load_program", "QUAT_NORM_TOL", "AXES_TOL"]

#: A quaternion's norm must be within this of 1 (it is then normalized).
QUAT_NORM_TOL = 1e-3
#: A rotation vector longer than this (rad) is refused: two full turns; a stream's continuous
#: rotation vectors may pass 2 pi, but degrees written under ``angle = "rad"`` mostly exceed it.
MAX_ROTVEC = 4 * math.pi
#: Axis vectors: max |A^T A - I| (A = the columns x_axis, y_axis, z_axis) must not exceed this.
AXES_TOL = 1e-6

LENGTH_UNITS = {"m": 1.0, "mm": 1e-3}
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
MODES = ("interpolate", "approximate")
SPACINGS = ("chord", "centripetal")
DEGREES = (3, 5)

_TOP_KEYS = ("name", "description", "robot", "units", "degree", "mode", "spacing",
             "position_tol", "angle_tol", "limits", "servo", "waypoints")
_UNIT_KEYS = ("length", "angle")
_LIMIT_KEYS = ("max_speed", "max_acceleration", "max_angular_speed", "max_angular_acceleration")
_SERVO_KEYS = ("lookahead_time", "gain")
_WAYPOINT_KEYS = ("pose", "position", "quaternion", "x_axis", "y_axis", "z_axis", "time")
_FORMS = {  # form -> the keys it needs, beside which no other pose key may appear
    "pose": ("pose",),
    "quaternion": ("position", "quaternion"),
    "axes": ("position", "x_axis", "y_axis", "z_axis"),
}
_VECTOR_LEN = {"pose": 6, "position": 3, "quaternion": 4, "x_axis": 3, "y_axis": 3, "z_axis": 3}


# --------------------------------------------------------------------------------- validation

def _err(msg, path, entry):
    return ProgramError(msg, path, entry)


def _check_keys(table, allowed, path, entry):
    for key in table:
        if key not in allowed:
            near = difflib.get_close_matches(key, allowed, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else f"; allowed: {', '.join(allowed)}"
            raise _err(f"unknown key {key!r}{hint}", path, f"{entry}.{key}" if entry else key)


def _finite(value, path, entry, *, positive=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(f"expected a number, got {value!r}", path, entry)
    v = float(value)
    if not math.isfinite(v):
        raise _err(f"expected a finite number, got {value!r}", path, entry)
    if positive and v <= 0:
        raise _err(f"must be > 0, got {value!r}", path, entry)
    return v


def _vector(value, n, path, entry):
    if not isinstance(value, (list, tuple)):
        raise _err(f"expected a list of {n} numbers, got {value!r}", path, entry)
    if len(value) != n:
        raise _err(f"expected {n} numbers, got {len(value)}: {list(value)!r}", path, entry)
    out = []
    for j, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise _err(f"element {j} must be a finite number, got {v!r} in {list(value)!r}", path, entry)
        out.append(float(v))
    return tuple(out)


def _string(value, path, entry, choices=None):
    if not isinstance(value, str):
        raise _err(f"expected a string, got {value!r}", path, entry)
    if choices is not None and value not in choices:
        raise _err(f"unknown value {value!r}; expected one of {', '.join(map(repr, choices))}",
                   path, entry)
    return value


# ----------------------------------------------------------------------------------- waypoint

@dataclass(frozen=True)
class Waypoint:
    """One taught key pose, as written in the file (file units; exactly one pose form).

    Attributes
    ----------
    pose : tuple of 6 float or None
        UR form ``(x, y, z, rx, ry, rz)``: position and rotation vector (axis times angle).
    position : tuple of 3 float or None
        Position, with ``quaternion`` or with the three axes.
    quaternion : tuple of 4 float or None
        Orientation as a unit quaternion in (w, x, y, z) order.
    x_axis, y_axis, z_axis : tuple of 3 float or None
        Orientation as the frame's axes (the columns of its rotation matrix; the paper's form).
    time : float or None
        Time stamp, s.
    """

    pose: tuple | None = None
    position: tuple | None = None
    quaternion: tuple | None = None
    x_axis: tuple | None = None
    y_axis: tuple | None = None
    z_axis: tuple | None = None
    time: float | None = None

    @property
    def form(self) -> str:
        """``"pose"``, ``"quaternion"`` or ``"axes"``."""
        if self.pose is not None:
            return "pose"
        return "quaternion" if self.quaternion is not None else "axes"

    @classmethod
    def from_frame(cls, position, rotation, time=None) -> "Waypoint":
        """A waypoint in pose form (m, rad) from a position (3,) and a rotation matrix (3, 3)."""
        rv = so3.matrix_to_rotvec(np.asarray(rotation, dtype=float))
        return cls(pose=tuple(float(v) for v in np.concatenate([np.asarray(position, float), rv])),
                   time=None if time is None else float(time))

    def items(self):
        """``(key, value)`` pairs that are set, in file order."""
        for key in _WAYPOINT_KEYS:
            v = getattr(self, key)
            if v is not None:
                yield key, v


def _parse_waypoint(table, i, path):
    entry = f"waypoints[{i}]"
    if not isinstance(table, dict):
        raise _err(f"expected a table ([[waypoints]]), got {table!r}", path, entry)
    _check_keys(table, _WAYPOINT_KEYS, path, entry)
    pose_keys = [k for k in table if k != "time"]
    forms = [f for f, keys in _FORMS.items() if keys[-1] in table]
    if len(forms) != 1:
        raise _err("needs exactly one pose form: pose = [x, y, z, rx, ry, rz], or position + "
                   "quaternion, or position + x_axis, y_axis, z_axis; got "
                   f"{', '.join(pose_keys) or 'none'}", path, entry)
    need = _FORMS[forms[0]]
    missing = [k for k in need if k not in table]
    extra = [k for k in pose_keys if k not in need]
    if missing:
        raise _err(f"{forms[0]} form needs {', '.join(need)}; missing {', '.join(missing)}", path, entry)
    if extra:
        raise _err(f"mixes pose forms: {', '.join(extra)} cannot go with {', '.join(need)}",
                   path, f"{entry}.{extra[0]}")
    kw = {k: _vector(table[k], _VECTOR_LEN[k], path, f"{entry}.{k}") for k in need}
    if "time" in table:
        kw["time"] = _finite(table["time"], path, f"{entry}.time")
    return Waypoint(**kw)


def _check_waypoint(w: Waypoint, i, path):
    """A Waypoint built in code (``from_poses``, teach) gets a file's checks: one pose form,
    finite numbers, so a NaN from an arm is named, not passed on."""
    entry = f"waypoints[{i}]"
    keys = [k for k, _ in w.items() if k != "time"]
    if not any(set(need) == set(keys) for need in _FORMS.values()):
        raise _err("needs exactly one pose form: pose, or position + quaternion, or position + "
                   f"x_axis, y_axis, z_axis; got {', '.join(keys) or 'none'}", path, entry)
    for k in keys:
        v = getattr(w, k)
        _vector(v.tolist() if isinstance(v, np.ndarray) else v, _VECTOR_LEN[k], path, f"{entry}.{k}")
    if w.time is not None:
        _finite(w.time, path, f"{entry}.time")


def _waypoint_frame(w: Waypoint, i, length, angle, path):
    """SI position (3,) and rotation (3, 3) of one waypoint; raises ProgramError."""
    entry = f"waypoints[{i}]"
    if w.pose is not None:
        p = np.array(w.pose[:3]) * length
        rv = np.array(w.pose[3:]) * angle
        theta = float(np.linalg.norm(rv))
        if theta > MAX_ROTVEC:
            # two full turns and more: almost surely degrees written under angle = "rad"
            hint = ": are these degrees? (units.angle = \"rad\")" if angle == 1.0 else ""
            raise _err(f"rotation vector {list(w.pose[3:])} turns {math.degrees(theta):.0f} degrees, more "
                       f"than two full turns{hint}", path, f"{entry}.pose")
        return p, so3.rotvec_to_matrix(rv)
    p = np.array(w.position) * length
    if w.quaternion is not None:
        q = np.array(w.quaternion)
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise _err(f"quaternion (w, x, y, z) {list(w.quaternion)!r} has norm {norm:.6g}; "
                       f"it must be 1 within {QUAT_NORM_TOL:g}", path, f"{entry}.quaternion")
        return p, so3.quat_to_matrix(q / norm)
    A = np.column_stack([w.x_axis, w.y_axis, w.z_axis])
    defect = float(np.max(np.abs(A.T @ A - np.eye(3))))
    if defect > AXES_TOL:
        raise _err(f"axes x {list(w.x_axis)!r}, y {list(w.y_axis)!r}, z {list(w.z_axis)!r} are not "
                   f"orthonormal: max |A^T A - I| = {defect:.3g} > {AXES_TOL:g} (write more digits)",
                   path, f"{entry}.x_axis")
    if np.linalg.det(A) < 0:
        raise _err(f"axes x {list(w.x_axis)!r}, y {list(w.y_axis)!r}, z {list(w.z_axis)!r} are "
                   "left-handed (x cross y = -z); a frame must be right-handed", path, f"{entry}.z_axis")
    try:
        return p, so3.nearest_rotation(A)
    except RotationError as e:  # pragma: no cover - excluded by the checks above
        raise _err(str(e), path, f"{entry}.x_axis") from None


# ------------------------------------------------------------------------------------ program

@dataclass(frozen=True)
class Program:
    """A validated taught program (see the module docstring for the file format).

    Numbers are stored as written, in the program's units; the SI views are
    :attr:`positions` (n, 3) m, :attr:`rotations` (n, 3, 3), :attr:`times` (n,) s or None
    (shifted so the first waypoint is at 0), :attr:`limits` (SI :class:`Limits`, ``None`` where
    the program sets none), :attr:`position_tol_si` and :attr:`angle_tol_si`.

    Raises
    ------
    ProgramError
        On any invalid field, naming the file (``path``), the entry and the value.
    """

    robot: str
    waypoints: tuple
    length_unit: str = "m"
    angle_unit: str = "rad"
    degree: int = 5
    mode: str = "interpolate"
    spacing: str = "chord"
    position_tol: float | None = None
    angle_tol: float | None = None
    limit_values: dict = field(default_factory=dict)
    servo: dict = field(default_factory=dict)
    name: str | None = None
    description: str | None = None
    path: str | None = field(default=None, compare=False)

    def __post_init__(self):
        path = self.path
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        set_("waypoints", tuple(self.waypoints))
        set_("limit_values", dict(self.limit_values))
        set_("servo", dict(self.servo))
        _string(self.length_unit, path, "units.length", tuple(LENGTH_UNITS))
        _string(self.angle_unit, path, "units.angle", tuple(ANGLE_UNITS))
        if isinstance(self.degree, bool) or not isinstance(self.degree, int) or self.degree not in DEGREES:
            raise _err(f"degree must be 3 or 5, got {self.degree!r}", path, "degree")
        _string(self.mode, path, "mode", MODES)
        _string(self.spacing, path, "spacing", SPACINGS)
        if self.name is not None:
            _string(self.name, path, "name")
        if self.description is not None:
            _string(self.description, path, "description")
        L, A = LENGTH_UNITS[self.length_unit], ANGLE_UNITS[self.angle_unit]

        for key in ("position_tol", "angle_tol"):
            v = getattr(self, key)
            if self.mode == "approximate":
                if v is None:
                    raise _err(f"mode = \"approximate\" needs {key}", path, key)
                set_(key, _finite(v, path, key, positive=True))
            elif v is not None:
                raise _err(f"{key} only applies to mode = \"approximate\" (mode is {self.mode!r})",
                           path, key)
        _check_keys(self.limit_values, _LIMIT_KEYS, path, "limits")
        lim = {k: _finite(v, path, f"limits.{k}", positive=True) for k, v in self.limit_values.items()}
        set_("limit_values", lim)
        scale = {"max_speed": L, "max_acceleration": L, "max_angular_speed": A,
                 "max_angular_acceleration": A}
        set_("limits", Limits(**{k: v * scale[k] for k, v in lim.items()}))
        _check_keys(self.servo, _SERVO_KEYS, path, "servo")
        set_("servo", {k: _finite(v, path, f"servo.{k}", positive=True) for k, v in self.servo.items()})

        wps = self.waypoints
        for i, w in enumerate(wps):
            if not isinstance(w, Waypoint):
                raise _err(f"expected a Waypoint, got {w!r}", path, f"waypoints[{i}]")
            _check_waypoint(w, i, path)
        if len(wps) < 2:
            raise _err(f"a program needs at least 2 waypoints, got {len(wps)}", path, "waypoints")
        if self.mode == "approximate" and len(wps) < self.degree + 2:
            raise _err(f"mode = \"approximate\" fits a dense demonstration: needs at least "
                       f"{self.degree + 2} waypoints for degree {self.degree}, got {len(wps)}",
                       path, "waypoints")
        timed = [w.time is not None for w in wps]
        if any(timed) and not all(timed):
            i = timed.index(False) if timed[0] else timed.index(True)
            raise _err("either every waypoint has a time or none has; "
                       f"waypoints[0] {'has' if timed[0] else 'has none'} but waypoints[{i}] "
                       f"{'has none' if timed[0] else 'has'}", path, f"waypoints[{i}].time")
        if all(timed):
            for i in range(1, len(wps)):
                if not wps[i].time > wps[i - 1].time:
                    what = "duplicate" if wps[i].time == wps[i - 1].time else "decreasing"
                    raise _err(f"{what} time {wps[i].time!r} s: times must increase strictly "
                               f"(waypoints[{i - 1}].time = {wps[i - 1].time!r})",
                               path, f"waypoints[{i}].time")
        P = np.empty((len(wps), 3))
        R = np.empty((len(wps), 3, 3))
        for i, w in enumerate(wps):
            P[i], R[i] = _waypoint_frame(w, i, L, A, path)
        P.setflags(write=False)
        R.setflags(write=False)
        set_("positions", P)
        set_("rotations", R)
        if all(timed):
            t = np.array([w.time for w in wps]) - wps[0].time
            t.setflags(write=False)
            set_("times", t)
        else:
            set_("times", None)

    # --------------------------------------------------------------------- derived / robot
    @property
    def position_tol_si(self) -> float | None:
        """Approximation position tolerance, m (approximate mode)."""
        return None if self.position_tol is None else self.position_tol * LENGTH_UNITS[self.length_unit]

    @property
    def angle_tol_si(self) -> float | None:
        """Approximation rotation tolerance, rad (approximate mode)."""
        return None if self.angle_tol is None else self.angle_tol * ANGLE_UNITS[self.angle_unit]

    def robot_path(self) -> str:
        """The robot as :func:`load_robot` takes it: a name, or a path resolved against the file."""
        s = self.robot
        if s.endswith(".toml") or os.sep in s or "/" in s:
            p = Path(s).expanduser()
            if not p.is_absolute() and self.path is not None:
                p = Path(self.path).resolve().parent / p
            return str(p)
        return s

    def robot_config(self) -> RobotConfig:
        """Load the program's robot config.

        Raises
        ------
        ProgramError
            Unknown robot or bad robot file, named as this program's ``robot`` entry.
        """
        try:
            return load_robot(self.robot_path())
        except ProgramError as e:
            raise _err(f"robot {self.robot!r}: {e}", self.path, "robot") from None

    def check_servo(self, config: RobotConfig) -> None:
        """Check the servo overrides against what the robot's driver accepts.

        Raises
        ------
        ProgramError
            UR ``servoL`` takes lookahead_time in [0.03, 0.2] s and gain in [100, 2000].
        """
        if config.driver != "ur":
            return
        for key, lo, hi in (("lookahead_time", 0.03, 0.2), ("gain", 100.0, 2000.0)):
            v = self.servo.get(key)
            if v is not None and not lo <= v <= hi:
                raise _err(f"{v!r} is outside [{lo:g}, {hi:g}], the range UR servoL accepts",
                           self.path, f"servo.{key}")

    @classmethod
    def from_poses(cls, robot, poses, times=None, **kw) -> "Program":
        """A program (m, rad) from UR poses ``(n, 6)`` [x, y, z, rx, ry, rz] and optional times."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 6:
            raise ProgramError(f"poses must have shape (n, 6), got {poses.shape}", kw.get("path"), "waypoints")
        ts = [None] * len(poses) if times is None else [float(t) for t in times]
        wps = [Waypoint(pose=tuple(map(float, p)), time=t) for p, t in zip(poses, ts)]
        return cls(robot=str(robot), waypoints=wps, **kw)

    def replace(self, **changes) -> "Program":
        """A copy with some fields changed (validated again)."""
        kw = {f: getattr(self, f) for f in self.__dataclass_fields__}
        kw.update(changes)
        return Program(**kw)

    # --------------------------------------------------------------------------------- save
    def to_toml(self) -> str:
        """The program as TOML text (a small subset: strings, numbers, arrays, tables)."""
        out = []
        if self.name is not None:
            out.append(f"name = {_toml_str(self.name)}")
        if self.description is not None:
            out.append(f"description = {_toml_str(self.description)}")
        out.append(f"robot = {_toml_str(self.robot)}")
        out.append(f"units = {{ length = {_toml_str(self.length_unit)}, angle = {_toml_str(self.angle_unit)} }}")
        out.append(f"degree = {int(self.degree)}")
        out.append(f"mode = {_toml_str(self.mode)}")
        out.append(f"spacing = {_toml_str(self.spacing)}")
        for key in ("position_tol", "angle_tol"):
            if getattr(self, key) is not None:
                out.append(f"{key} = {_toml_float(getattr(self, key))}")
        for section, table in (("limits", self.limit_values), ("servo", self.servo)):
            if table:
                out.append(f"\n[{section}]")
                out.extend(f"{k} = {_toml_float(v)}" for k, v in table.items())
        for w in self.waypoints:
            out.append("\n[[waypoints]]")
            for k, v in w.items():
                val = _toml_float(v) if k == "time" else "[" + ", ".join(map(_toml_float, v)) + "]"
                out.append(f"{k} = {val}")
        return "\n".join(out) + "\n"

    def save(self, path) -> Path:
        """Write the program to ``path`` atomically and return the path.

        The text goes to a temporary file in the same folder, is flushed and fsync'ed, then
        renamed over ``path`` with :func:`os.replace`; on any failure the temporary file is
        removed and an existing ``path`` is left as it was. A relative ``robot`` path is
        rewritten as absolute when saving to another folder, so the copy still finds it.

        Raises
        ------
        OSError
            The folder is not writable, the disk is full, ...
        """
        path = Path(path)
        prog = self
        if self.robot_path() != self.robot and not Path(self.robot).is_absolute() and (
                self.path is None or Path(self.path).resolve().parent != path.resolve().parent):
            prog = self.replace(robot=str(Path(self.robot_path()).resolve()))
        _atomic_write(path, prog.to_toml())
        return path


def _toml_str(s: str) -> str:
    esc = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\t": "\\t", "\r": "\\r", "\b": "\\b", "\f": "\\f"}
    return '"' + "".join(esc.get(c, c if ord(c) >= 0x20 and ord(c) != 0x7F else f"\\u{ord(c):04x}")
                         for c in s) + '"'


def _toml_float(v) -> str:
    # repr is the shortest text that reads back to the same double; TOML accepts its forms
    # ("0.1", "1e-05", "1e+16", "-0.0") for finite values, which validation guarantees.
    return repr(float(v))


def _atomic_write(path: Path, text: str) -> None:
    try:
        _write_replace(path, text)
    except OSError as e:
        # Name the program file: the error may name only the temporary file, or nothing at
        # all (a full disk); the file itself is unchanged either way.
        raise OSError(e.errno, f"not saved ({e.strerror or e}); the file is unchanged", str(path)) from e


def _write_replace(path: Path, text: str) -> None:
    folder = path.resolve().parent
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        try:  # keep an existing file's permissions; a new one gets the usual umask default
            mode = os.stat(path).st_mode & 0o777
        except FileNotFoundError:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - some filesystems refuse fsync on folders
        pass


# -------------------------------------------------------------------------------------- load

def load_program(path) -> Program:
    """Read and validate a program file.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.toml`` program file.

    Returns
    -------
    Program

    Raises
    ------
    ProgramError
        Missing or unreadable file, invalid TOML, unknown keys, bad values, unknown robot; the
        message names the file, the entry (e.g. ``waypoints[3].quaternion``) and the value.
    """
    path = Path(path)
    doc = read_toml(path, "program")

    _check_keys(doc, _TOP_KEYS, path, "")
    if "robot" not in doc:
        raise ProgramError("missing key 'robot' (a name in configs/robots/ or a path)", path, "robot")
    robot = _string(doc["robot"], path, "robot")
    if "units" not in doc:
        raise ProgramError('missing key \'units\': write units = { length = "m", angle = "rad" } '
                           '(length m | mm, angle rad | deg)', path, "units")
    units = doc["units"]
    if not isinstance(units, dict):
        raise ProgramError(f"expected a table {{ length = ..., angle = ... }}, got {units!r}", path, "units")
    _check_keys(units, _UNIT_KEYS, path, "units")
    for k in _UNIT_KEYS:
        if k not in units:
            raise ProgramError(f"missing key {k!r}", path, f"units.{k}")
    for section in ("limits", "servo"):
        if section in doc and not isinstance(doc[section], dict):
            raise ProgramError(f"expected a table [{section}], got {doc[section]!r}", path, section)
    if "waypoints" not in doc:
        raise ProgramError("no [[waypoints]]: a program needs at least 2", path, "waypoints")
    raw = doc["waypoints"]
    if not isinstance(raw, list):
        raise ProgramError(f"expected [[waypoints]] tables, got {raw!r}", path, "waypoints")
    waypoints = [_parse_waypoint(w, i, path) for i, w in enumerate(raw)]
    kw = {}
    for key in ("degree", "mode", "spacing", "position_tol", "angle_tol", "name", "description"):
        if key in doc:
            kw[key] = doc[key]
    prog = Program(robot=robot, waypoints=waypoints, length_unit=units["length"],
                   angle_unit=units["angle"], limit_values=doc.get("limits", {}),
                   servo=doc.get("servo", {}), path=str(path), **kw)
    prog.check_servo(prog.robot_config())  # an unknown robot is an error of the program file
    return prog
