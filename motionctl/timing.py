"""The time law: spacing key poses in time, and one uniform time scale that meets every limit.

Spacing (no user times). Consecutive key poses ``i, i+1`` are ``|Δp|`` apart in position and
``θ`` (geodesic angle) in rotation. Their parameter gap is::

    chord:        Δτ = max(|Δp| / v_max, θ / ω_max)  = max(|Δp|, L θ) / v_max,  L = v_max / ω_max
    centripetal:  Δτ = sqrt(max(|Δp| / v_max, θ / ω_max))

i.e. a chord length in a space where a rotation counts as the distance ``L θ`` the TCP travels
at full speed while the wrist turns ``θ`` at full angular speed (``L``, the characteristic
length v_max / ω_max, is about 0.32 m for a UR at 1 m/s and 3.14 rad/s), and the two combine
like simultaneous motions: the gap is the time the slower of the two needs. So rotation gets
time in proportion to what it costs (the rotation speed stays honest in mixed moves, and a
pure rotation is not squeezed into no time). The max (an inf-norm chord) rather than the sum
``|Δp| + L θ``: the sum over-weights gaps that both translate and rotate, and the position curve
then overshoots its neighbours (measured on ``pick_and_place.toml``, degree 5: 0.24 m above the
highest key pose with the sum, 0.06 m with the max). Centripetal spacing (exponent 1/2)
shortens long gaps relative to short ones and reduces overshoot further at sharp corners.

Scaling. Stretching time by ``s`` divides velocities by ``s`` and accelerations by ``s²``, so
one dense check of the four peaks gives the exact factor::

    s = max(v / v_max, sqrt(a / a_max), ω / ω_max, sqrt(α / α_max))

after which the binding limit is met with equality (to :data:`SCALE_MARGIN`) and the others
with room. The peaks are found on a dense sampling (per polynomial piece) and refined around
every candidate maximum, so a peak between samples is not missed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import so3
from .config import Limits
from .errors import PlanningError

__all__ = ["spacing", "LimitPeak", "LimitCheck", "check_limits", "scale_factor", "SCALE_MARGIN",
           "QUANTITIES"]

#: The planned peaks land this far (relative) below the binding limit, against rounding.
SCALE_MARGIN = 1e-5

#: (limit field, Kinematics attribute, exponent of the time scale, unit, label)
QUANTITIES = (
    ("max_speed", "v", 1, "m/s", "speed"),
    ("max_acceleration", "a", 2, "m/s^2", "acceleration"),
    ("max_angular_speed", "omega", 1, "rad/s", "angular speed"),
    ("max_angular_acceleration", "alpha", 2, "rad/s^2", "angular acceleration"),
)


def spacing(positions, rotations, limits: Limits, *, centripetal: bool = False,
            labels=None) -> np.ndarray:
    """Parameter values for key poses without times (chord or centripetal spacing).

    Parameters
    ----------
    positions : array_like, shape (n, 3)
        m.
    rotations : array_like, shape (n, 3, 3)
    limits : Limits
        ``max_speed`` and ``max_angular_speed`` set the characteristic length.
    centripetal : bool
        Square root of the chord gaps.
    labels : sequence of str, optional
        Names of the key poses for messages (default ``waypoints[i]``).

    Returns
    -------
    ndarray, shape (n,)
        Strictly increasing from 0, in "seconds at full speed" for chord spacing.

    Raises
    ------
    PlanningError
        Two consecutive key poses are the same pose (zero-length motion).
    """
    P = np.asarray(positions, dtype=float)
    R = np.asarray(rotations, dtype=float)
    dp = np.linalg.norm(np.diff(P, axis=0), axis=1)
    th = so3.angle_between(R[:-1], R[1:])
    gap = np.maximum(dp / limits.max_speed, th / limits.max_angular_speed)
    for i in np.nonzero(~(gap > 1e-12))[0]:
        name = (lambda j: labels[j]) if labels is not None else (lambda j: f"waypoints[{j}]")
        raise PlanningError(
            f"{name(i)} and {name(i + 1)} are the same pose (moved {dp[i]:.3g} m, "
            f"{math.degrees(th[i]):.3g} deg): zero-length motion between them; remove one, or "
            "give times to dwell")
    if centripetal:
        gap = np.sqrt(gap)
    return np.concatenate([[0.0], np.cumsum(gap)])


@dataclass(frozen=True)
class LimitPeak:
    """The largest value of one quantity over the motion, against its limit."""

    name: str           # limit field, e.g. "max_speed"
    label: str          # "speed"
    unit: str           # "m/s"
    peak: float
    t: float            # where, s
    limit: float
    exponent: int       # 1 for velocities, 2 for accelerations

    @property
    def ratio(self) -> float:
        """peak / limit (<= 1 is within the limit)."""
        return self.peak / self.limit

    @property
    def stretch(self) -> float:
        """Time stretch that brings this quantity exactly to its limit."""
        return self.ratio ** (1.0 / self.exponent)


@dataclass(frozen=True)
class LimitCheck:
    """The four peaks of a planned motion; ``scale`` is the time stretch the limits demand."""

    peaks: tuple

    @property
    def scale(self) -> float:
        return max(p.stretch for p in self.peaks)

    @property
    def binding(self) -> LimitPeak:
        return max(self.peaks, key=lambda p: p.stretch)

    def __getitem__(self, name) -> LimitPeak:
        for p in self.peaks:
            if p.name == name:
                return p
        raise KeyError(name)

    def violations(self, tol: float = 1e-9):
        """The peaks above their limits (ratio > 1 + tol), worst first."""
        return sorted((p for p in self.peaks if p.ratio > 1.0 + tol), key=lambda p: -p.stretch)


def _magnitudes(kin):
    return {attr: np.linalg.norm(getattr(kin, attr), axis=-1) for _, attr, _, _, _ in QUANTITIES}


def _candidates(f, keep=0.9, most=16):
    """Indices of the sampled local maxima within ``keep`` of the largest (at most ``most``)."""
    left = np.concatenate([[True], f[1:] >= f[:-1]])
    right = np.concatenate([f[:-1] >= f[1:], [True]])
    idx = np.nonzero(left & right & (f >= keep * f.max()))[0]
    if len(idx) > most:
        idx = idx[np.argsort(f[idx])[-most:]]
    return idx


def peaks(spline, per_span: int = 16, levels: int = 3, points: int = 17):
    """Peak |v|, |a|, |ω|, |α| of ``spline`` and where they occur.

    Dense sampling (``per_span`` points per polynomial piece), then ``levels`` rounds of local
    refinement (``points`` samples across the neighbourhood of every candidate maximum).

    Returns
    -------
    dict
        Kinematics attribute -> (peak, t).
    """
    t = spline.dense_times(per_span)
    kin = spline.kinematics(t)
    mags = _magnitudes(kin)
    best = {}
    windows = {}
    for attr, f in mags.items():
        i = int(np.argmax(f))
        best[attr] = (float(f[i]), float(t[i]))
        idx = _candidates(f)
        windows[attr] = np.stack([t[np.maximum(idx - 1, 0)], t[np.minimum(idx + 1, len(t) - 1)]], -1)
    frac = np.linspace(0.0, 1.0, points)
    for _ in range(levels):
        grids = {a: (w[:, :1] + (w[:, 1:] - w[:, :1]) * frac) for a, w in windows.items()}
        allt = np.concatenate([g.ravel() for g in grids.values()])
        mags = _magnitudes(spline.kinematics(allt))
        start = 0
        for attr, g in grids.items():
            f = mags[attr][start:start + g.size].reshape(g.shape)
            start += g.size
            j = np.argmax(f, axis=1)
            rows = np.arange(len(g))
            top = int(np.argmax(f[rows, j]))
            if f[top, j[top]] > best[attr][0]:
                best[attr] = (float(f[top, j[top]]), float(g[top, j[top]]))
            step = (g[:, 1] - g[:, 0])
            tj = g[rows, j]
            windows[attr] = np.stack([np.maximum(tj - step, spline.t_start),
                                      np.minimum(tj + step, spline.t_end)], -1)
    return best


def check_limits(spline, limits: Limits, per_span: int = 16) -> LimitCheck:
    """The peaks of ``spline`` against ``limits`` (all four must be set)."""
    found = peaks(spline, per_span)
    out = []
    for name, attr, expo, unit, label in QUANTITIES:
        lim = getattr(limits, name)
        if lim is None:
            raise ValueError(f"limit {name} is not set")
        pk, t = found[attr]
        out.append(LimitPeak(name=name, label=label, unit=unit, peak=pk, t=t, limit=float(lim),
                             exponent=expo))
    return LimitCheck(tuple(out))


def scale_factor(check: LimitCheck) -> float:
    """Time stretch that meets every limit, the binding one just below equality.

    Raises
    ------
    PlanningError
        The motion has no extent (every peak is zero).
    """
    s = check.scale
    if not s > 0:
        raise PlanningError("the motion has zero length: every key pose is the same pose")
    if not s < math.inf:
        raise PlanningError(f"the key poses are too close together in time: the motion's peaks overflow "
                            f"({check.binding.label} {check.binding.peak:.3g} {check.binding.unit}); space "
                            "the times out")
    return s * (1.0 + SCALE_MARGIN)


def violation_message(check: LimitCheck, where) -> str:
    """Say which limits the user's times exceed, where, and by how much.

    ``where(t)`` describes a time (e.g. "between waypoints[2] and waypoints[3]").
    """
    lines = []
    for p in check.violations():
        lines.append(f"{p.label} {p.peak:.4g} {p.unit} at t = {p.t:.3f} s ({where(p.t)}) exceeds "
                     f"{p.name} = {p.limit:.4g} {p.unit} by {100 * (p.ratio - 1):.1f}%")
    s = check.scale
    return ("the program's times exceed the limits:\n  " + "\n  ".join(lines)
            + f"\nstretch the times by {s:.4g}x (duration +{100 * (s - 1):.1f}%), or plan with "
            "--fit-limits to do so automatically")
