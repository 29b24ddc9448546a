"""Benchmark: the real ur_rtde client streams servoL to the simulated UR controller at 500 Hz.

    python bench/bench_ur.py                  # 60 s (the acceptance run)
    python bench/bench_ur.py --seconds 10     # shorter

The simulated controller (sim.ur, its own process, on 127.0.0.31 by default) is driven through
motionctl's URRobot driver, i.e. RTDEControlInterface.servoL plus the driver's per-cycle link
and safety checks, on absolute 2 ms deadlines (motionctl.clock.RealClock: sleep, then spin).
The target is a 5 cm circle at 0.1 Hz around the start pose. Reported:

* the client's send times and the controller's arrival times: mean rate (and its ratio to
  the requested 500 Hz, the reference), period error |period - 2 ms| p50 / p99 / max, periods
  over 4 ms;
* whether every target arrived, exactly (the same doubles) and in order;
* the controller's own tick overruns.

Target (issue 5): mean rate >= 499 Hz with every target arriving in order. The machine may be
shared: timing figures are what this run saw.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))   # run from a checkout

from motionctl.clock import RealClock  # noqa: E402
from motionctl.config import load_robot  # noqa: E402
from motionctl.drivers.ur import URRobot  # noqa: E402
from sim.ur.server import URSimulator  # noqa: E402


def period_stats(t, period):
    d = np.diff(np.asarray(t))
    err = np.abs(d - period)
    return {"rate": (len(t) - 1) / (t[-1] - t[0]), "p50": np.percentile(err, 50),
            "p99": np.percentile(err, 99), "max": err.max(), "long": int(np.sum(d > 2 * period))}


def show(name, s, rate):
    print(f"  {name:<22} mean rate {s['rate']:8.3f} Hz ({s['rate'] / rate:.5f} of {rate:g} Hz)  "
          f"period error p50 {s['p50'] * 1e6:6.1f} us  p99 {s['p99'] * 1e6:7.1f} us  "
          f"max {s['max'] * 1e3:6.2f} ms  periods > {2e3 / rate:g} ms: {s['long']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="stream length, s (default 60)")
    ap.add_argument("--host", default="127.0.0.31", help="loopback address for the simulator")
    ap.add_argument("--watchdog-hz", type=float, default=2.0,
                    help="controller watchdog while streaming (default 2 Hz: a shared machine may "
                         "pause this process for more than the driver's default 0.1 s)")
    args = ap.parse_args(argv)
    cfg = load_robot("ur5e")
    rate = cfg.rate_hz
    dt = 1.0 / rate
    n = int(round(args.seconds * rate))

    with URSimulator(args.host) as sim:
        robot = URRobot(cfg, host=args.host, watchdog_hz=args.watchdog_hz)
        with robot:
            x0, y0, z0, rx, ry, rz = (float(v) for v in robot.actual_pose())
            w, r = 2.0 * math.pi * 0.1, 0.05
            poses = [(x0 + r * (math.cos(w * k * dt) - 1.0), y0 + r * math.sin(w * k * dt), z0, rx, ry, rz)
                     for k in range(n)]
            clock = RealClock()
            sent_t = np.empty(n)
            robot.start_streaming()
            servo, now, wait = robot.servo, clock.now, clock.wait_until
            t0 = now() + 0.01
            for k in range(n):
                wait(t0 + k * dt)
                sent_t[k] = time.monotonic()
                servo(poses[k])
            robot.stop()
            end = time.monotonic() + 5.0
            while len(rec := sim.servo_targets()) < n and time.monotonic() < end:
                time.sleep(0.05)
            overruns = sim._call("tick_overruns")

    got = [tuple(x.pose) for x in rec]
    complete = got == poses
    arrived = np.array([x.t for x in rec])
    ordered = bool(np.all(np.diff(arrived) >= 0)) and [x.connection for x in rec].count(rec[0].connection) == len(rec)
    print(f"ur_rtde servoL -> simulated UR controller, {args.seconds:g} s at {rate:g} Hz ({n} targets, "
          f"watchdog {args.watchdog_hz:g} Hz)")
    show("client sends", period_stats(sent_t, dt), rate)
    arr = period_stats(arrived, dt)
    show("controller arrivals", arr, rate)
    print(f"  targets received: {len(rec)} of {n}; every target, exact and in order: "
          f"{'yes' if complete and ordered else 'NO'}")
    print(f"  controller tick overruns: {overruns}")
    ok = complete and ordered and arr["rate"] >= 499.0
    print("PASS" if ok else "FAIL", "(target: mean rate >= 499 Hz, every target in order)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
