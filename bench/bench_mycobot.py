"""myCobot serial stack: our codec and driver against the vendor's pymycobot, same run.

    python bench/bench_mycobot.py [--n 20000] [--rtt 200]

Prints, each as a ratio to the vendor's figure measured here and now:

1. encoding SEND_COORDS frames (codec.send_coords vs pymycobot CommandGenerator.send_coords);
2. decoding GET_COORDS replies (our incremental Decoder on one stream vs pymycobot's
   DataProcessor._process_received per frame, the client's parser);
3. request/ack round trips over a pty to the emulator (our driver's servo() and actual_pose()
   vs MyCobot280.send_coords / get_coords). A pty has no baud rate: these are software latencies;
   the wire time at 115200 baud is printed beside them.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from motionctl.config import load_robot  # noqa: E402
from motionctl.drivers import mycobot_codec as codec  # noqa: E402
from motionctl.drivers.mycobot import MyCobotRobot  # noqa: E402
from motionctl.euler import rpy_to_matrix  # noqa: E402
from motionctl import so3  # noqa: E402
from sim.mycobot import MyCobotDevice  # noqa: E402


def best_of(fn, repeat=3):
    """Smallest wall time of ``repeat`` runs of ``fn()`` (least disturbed by other load)."""
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="frames to encode / decode")
    ap.add_argument("--rtt", type=int, default=200, help="round trips over the pty")
    a = ap.parse_args(argv)
    from pymycobot import CommandGenerator, MyCobot280
    from pymycobot.common import DataProcessor, ProtocolCode

    rng = np.random.default_rng(0)
    ints = rng.integers([-2800, -2800, -700, -18000, -9000, -18000], [2800, 2800, 4100, 18000, 9000, 18000],
                        size=(a.n, 6))
    values = [[int(n) / 10 for n in r[:3]] + [int(n) / 100 for n in r[3:]] for r in ints]
    gen = CommandGenerator()

    print(f"myCobot bench: {a.n} frames, {a.rtt} round trips (2 shared cores: figures are noisy)")
    t_ours = best_of(lambda: [codec.send_coords(v, 50, 1) for v in values])
    t_vend = best_of(lambda: [bytes(gen.send_coords(v, 50, 1)[0]) for v in values])
    print(f"encode SEND_COORDS   ours {1e6 * t_ours / a.n:7.2f} us/frame   pymycobot "
          f"{1e6 * t_vend / a.n:7.2f} us/frame   ratio ours/vendor {t_ours / t_vend:.2f}")

    frames = [codec.coords_reply(tuple(int(x) for x in r)) for r in ints]
    stream = b"".join(frames)
    dp = DataProcessor()
    t_ours = best_of(lambda: codec.Decoder("reply").feed(stream))
    t_vend = best_of(lambda: [dp._process_received(f, ProtocolCode.GET_COORDS) for f in frames])
    print(f"decode GET_COORDS    ours {1e6 * t_ours / a.n:7.2f} us/frame   pymycobot "
          f"{1e6 * t_vend / a.n:7.2f} us/frame   ratio ours/vendor {t_ours / t_vend:.2f}")

    cfg = load_robot("mycobot280")
    down = so3.matrix_to_rotvec(rpy_to_matrix(np.radians([180.0, 0.0, 0.0])))
    with MyCobotDevice(coords=(150.0, 0.0, 150.0, 180.0, 0.0, 0.0), fresh_mode=1) as dev:
        mc = MyCobot280(dev.path)
        drv = MyCobotRobot(cfg, port=dev.path)
        drv.connect()
        drv.start_streaming()
        res = {}
        for name, fn in [
            ("ours servo()", lambda k: drv.servo(np.concatenate([[0.15 + 1e-5 * (k % 50), 0.0, 0.15], down]))),
            ("vendor send_coords", lambda k: mc.send_coords([150.0 + 0.01 * (k % 50), 0, 150.0, 180.0, 0, 0], 50, 1)),
            ("ours actual_pose()", lambda k: drv.actual_pose()),
            ("vendor get_coords", lambda k: mc.get_coords()),
        ]:
            lat = []
            for k in range(a.rtt):
                t = time.perf_counter()
                fn(k)
                lat.append(time.perf_counter() - t)
            res[name] = (statistics.median(lat), max(lat))
        drv.stop()
        drv.close()
        mc.close()
    wire_send = (19 + 6) * 10 / 115200
    wire_get = (5 + 17) * 10 / 115200
    for ours, vend, wire in [("ours servo()", "vendor send_coords", wire_send),
                             ("ours actual_pose()", "vendor get_coords", wire_get)]:
        (mo, xo), (mv, xv) = res[ours], res[vend]
        print(f"pty round trip {ours:20s} p50 {1e3 * mo:6.3f} ms max {1e3 * xo:6.2f} ms | "
              f"{vend:18s} p50 {1e3 * mv:6.3f} ms max {1e3 * xv:6.2f} ms | ratio p50 {mo / mv:.2f} "
              f"| wire at 115200 baud {1e3 * wire:.2f} ms")
    per_cycle = res["ours servo()"][0] + res["ours actual_pose()"][0] + wire_send + wire_get
    print(f"one loop cycle (servo + actual_pose) needs ~{1e3 * per_cycle:.1f} ms incl. wire time:"
          f" at most ~{1 / per_cycle:.0f} Hz on the link; the config streams at {cfg.rate_hz:g} Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
