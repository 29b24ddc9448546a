"""The control loop's run log: buffers preallocated for the whole run, saved after it.

The loop writes one row per cycle into arrays sized for every slot of the trajectory (nothing
grows, nothing touches the disk during the run); after the run the filled part is saved as
``.npz`` (and ``.csv`` on request) and summarized as timing and tracking statistics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["RunLog", "TimingStats", "TrackingStats"]

_CSV_COLUMNS = (["cycle", "slot", "t", "wall", "late", "compute", "busy"]
                + [f"cmd_{c}" for c in ("x", "y", "z", "rx", "ry", "rz")]
                + [f"act_{c}" for c in ("x", "y", "z", "rx", "ry", "rz")])


class RunLog:
    """Per-cycle record of one run.

    Parameters
    ----------
    capacity : int
        Rows to preallocate: the number of slots of the trajectory.
    period : float
        Control period, s.

    Attributes
    ----------
    n : int
        Rows filled (cycles whose target was sent).
    slot : ndarray of int, (capacity,)
        Slot index k of each cycle: its scheduled time is ``k * period`` after the start.
    t : ndarray, (capacity,)
        Trajectory time sampled, s (``min(k * period, duration)``).
    wall : ndarray, (capacity,)
        Clock time at which the cycle woke, s after the first cycle's schedule.
    late : ndarray, (capacity,)
        Wake time minus the slot's scheduled time, s.
    compute : ndarray, (capacity,)
        Sample + project + convert + checks, s (``perf_counter``, real time even on a virtual clock).
    busy : ndarray, (capacity,)
        The whole cycle including the driver call, the actual-pose read and logging, s.
    cmd, act : ndarray, (capacity, 6)
        Commanded and actual pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector).
    meta : dict
        Run facts saved with the log (rate, duration, status, error message, ...).
    """

    def __init__(self, capacity: int, period: float):
        capacity = int(capacity)
        self.period = float(period)
        self.n = 0
        self.slot = np.zeros(capacity, dtype=np.int64)
        self.t = np.full(capacity, np.nan)
        self.wall = np.full(capacity, np.nan)
        self.late = np.full(capacity, np.nan)
        self.compute = np.full(capacity, np.nan)
        self.busy = np.full(capacity, np.nan)
        self.cmd = np.full((capacity, 6), np.nan)
        self.act = np.full((capacity, 6), np.nan)
        self.meta = {}

    def __len__(self):
        return self.n

    def arrays(self) -> dict:
        """The filled rows, as a dict of arrays (views)."""
        n = self.n
        return {"slot": self.slot[:n], "t": self.t[:n], "wall": self.wall[:n], "late": self.late[:n],
                "compute": self.compute[:n], "busy": self.busy[:n], "cmd": self.cmd[:n], "act": self.act[:n]}

    # -- files ------------------------------------------------------------------------------------
    def save_npz(self, path) -> None:
        """Write the filled rows and ``meta`` (as ``meta_<key>`` entries) to ``path``."""
        meta = {f"meta_{k}": np.asarray("" if v is None else v) for k, v in self.meta.items()}
        with open(path, "wb") as f:
            np.savez_compressed(f, period=self.period, **self.arrays(), **meta)

    def save_csv(self, path) -> None:
        """Write one line per cycle: ``cycle, slot, t, wall, late, compute, busy, cmd_*, act_*``."""
        a = self.arrays()
        n = self.n
        table = np.column_stack([np.arange(n), a["slot"], a["t"], a["wall"], a["late"], a["compute"],
                                 a["busy"], a["cmd"], a["act"]]) if n else np.zeros((0, len(_CSV_COLUMNS)))
        fmt = ["%d", "%d"] + ["%.9g"] * (len(_CSV_COLUMNS) - 2)
        with open(path, "w", newline="") as f:
            np.savetxt(f, table, fmt=fmt, delimiter=",", header=",".join(_CSV_COLUMNS), comments="")

    @classmethod
    def load(cls, path) -> "RunLog":
        """Read a log written by :meth:`save_npz`."""
        with np.load(path) as z:
            n = len(z["t"])
            period = float(z["period"])
            if not (np.isfinite(period) and period > 0):
                raise ValueError(f"period {period!r} s is not a positive number")
            log = cls(n, period)
            for k in ("slot", "t", "wall", "late", "compute", "busy", "cmd", "act"):
                getattr(log, k)[:] = z[k]
            log.n = n
            log.meta = {k[5:]: z[k].item() for k in z.files if k.startswith("meta_")}
        return log

    # -- statistics -------------------------------------------------------------------------------
    def timing(self) -> "TimingStats":
        """Timing statistics of the filled rows."""
        return TimingStats.from_log(self)

    def tracking(self) -> "TrackingStats":
        """Tracking statistics (actual against commanded) of the filled rows."""
        return TrackingStats.from_log(self)


def _pct(x, q):
    return float(np.percentile(x, q)) if len(x) else math.nan


@dataclass
class TimingStats:
    """Per-cycle timing of a run (times in seconds; ``str()`` prints us / ms).

    ``period_error`` is the interval between consecutive cycle starts minus the period, in
    absolute value; ``overruns`` counts the cycles that woke a full period or more late (the
    loop then skipped the slots it could no longer honour, ``skipped`` in all).
    """

    cycles: int
    period: float
    compute_p50: float
    compute_p99: float
    compute_max: float
    busy_p50: float
    busy_p99: float
    busy_max: float
    period_error_p50: float
    period_error_p99: float
    period_error_max: float
    late_p99: float
    late_max: float
    overruns: int
    skipped: int
    mean_rate: float

    @classmethod
    def from_log(cls, log: RunLog) -> "TimingStats":
        a = log.arrays()
        n = log.n
        perr = np.abs(np.diff(a["wall"]) - log.period) if n > 1 else np.zeros(0)
        span = float(a["wall"][-1] - a["wall"][0]) if n > 1 else 0.0
        slots = np.diff(a["slot"]) if n > 1 else np.zeros(0, dtype=int)
        busy = a["busy"][np.isfinite(a["busy"])]
        return cls(
            cycles=n, period=log.period,
            compute_p50=_pct(a["compute"], 50), compute_p99=_pct(a["compute"], 99),
            compute_max=float(a["compute"].max()) if n else math.nan,
            busy_p50=_pct(busy, 50), busy_p99=_pct(busy, 99), busy_max=float(busy.max()) if len(busy) else math.nan,
            period_error_p50=_pct(perr, 50), period_error_p99=_pct(perr, 99),
            period_error_max=float(perr.max()) if len(perr) else math.nan,
            late_p99=_pct(a["late"], 99), late_max=float(a["late"].max()) if n else math.nan,
            overruns=int(np.count_nonzero(slots > 1)), skipped=int(np.sum(slots[slots > 1] - 1)),
            mean_rate=(n - 1) / span if span > 0 else math.nan,
        )

    def __str__(self):
        us, ms = 1e6, 1e3
        if self.cycles == 0:
            return "timing: no cycles ran"
        return (f"timing: {self.cycles} cycles, mean rate {self.mean_rate:.3f} Hz "
                f"(nominal {1 / self.period:.6g} Hz)\n"
                f"  compute (sample+project+checks): p50 {self.compute_p50 * us:.1f} us, "
                f"p99 {self.compute_p99 * us:.1f} us, max {self.compute_max * us:.1f} us\n"
                f"  whole cycle (with driver, log):  p50 {self.busy_p50 * us:.1f} us, "
                f"p99 {self.busy_p99 * us:.1f} us, max {self.busy_max * us:.1f} us\n"
                f"  period error: p50 {self.period_error_p50 * ms:.3f} ms, p99 {self.period_error_p99 * ms:.3f} ms, "
                f"max {self.period_error_max * ms:.3f} ms; overruns {self.overruns} "
                f"({self.skipped} slots skipped)")


@dataclass
class TrackingStats:
    """How closely the actual pose followed the command (m, rad, s).

    ``lag`` is the time shift of the actual path that best matches the commanded one (least
    mean squared position error, or rotation if the motion does not translate), refined to a
    fraction of a cycle; ``residual_max`` the largest position error left after removing it.
    ``None`` when there is nothing to measure (fewer than 3 cycles, or no motion).
    """

    max_error: float
    mean_error: float
    max_angle: float
    mean_angle: float
    lag: float | None
    residual_max: float | None

    @classmethod
    def from_log(cls, log: RunLog) -> "TrackingStats":
        from . import so3

        a = log.arrays()
        cmd, act = a["cmd"], a["act"]
        ok = np.all(np.isfinite(act), axis=1) & np.all(np.isfinite(cmd), axis=1)
        cmd, act = cmd[ok], act[ok]
        if len(cmd) == 0:
            return cls(math.nan, math.nan, math.nan, math.nan, None, None)
        e = np.linalg.norm(act[:, :3] - cmd[:, :3], axis=1)
        Rc = so3.rotvec_to_matrix(cmd[:, 3:])
        Ra = so3.rotvec_to_matrix(act[:, 3:])
        ang = np.asarray(so3.angle_between(Rc, Ra), dtype=float)
        lag, resid = _lag(cmd, act, Rc, Ra, log.period)
        return cls(float(e.max()), float(e.mean()), float(ang.max()), float(ang.mean()), lag, resid)

    def __str__(self):
        if not math.isfinite(self.max_error):
            return "tracking: no cycles with an actual pose"
        s = (f"tracking: position error max {self.max_error * 1e3:.3f} mm, mean {self.mean_error * 1e3:.3f} mm; "
             f"rotation error max {math.degrees(self.max_angle):.3f} deg, mean {math.degrees(self.mean_angle):.3f} deg")
        if self.lag is not None:
            s += f"\n  lag {self.lag * 1e3:.1f} ms"
            if self.residual_max is not None:
                s += f"; position error after removing the lag: max {self.residual_max * 1e3:.3f} mm"
        return s


def _lag(cmd, act, Rc, Ra, period, max_lag=0.5):
    """Shift (s) of ``act`` behind ``cmd`` with the least mean squared error, and the residual."""
    from . import so3

    n = len(cmd)
    smax = min(n // 2, int(round(max_lag / period)))
    if smax < 1:
        return None, None
    path = float(np.sum(np.linalg.norm(np.diff(cmd[:, :3], axis=0), axis=1)))
    use_pos = path > 1e-3
    if not use_pos and float(np.max(so3.angle_between(Rc[:1], Rc))) < 1e-3:
        return None, None
    cost = np.empty(smax + 1)
    for s in range(smax + 1):
        if use_pos:
            d = act[s:, :3] - cmd[:n - s, :3]
            cost[s] = np.mean(np.einsum("ij,ij->i", d, d))
        else:
            cost[s] = np.mean(np.asarray(so3.angle_between(Rc[:n - s], Ra[s:])) ** 2)
    s = int(np.argmin(cost))
    frac = 0.0
    if 0 < s < smax:  # parabola through the minimum and its neighbours
        c0, c1, c2 = cost[s - 1], cost[s], cost[s + 1]
        den = c0 - 2 * c1 + c2
        if den > 0:
            frac = 0.5 * (c0 - c2) / den
    resid = float(np.sqrt(np.max(np.einsum("ij,ij->i", act[s:, :3] - cmd[:n - s, :3], act[s:, :3] - cmd[:n - s, :3]))))
    return (s + frac) * period, resid
