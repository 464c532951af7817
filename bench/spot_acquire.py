"""Acquire cost of the Spot driver against the local fake Spot (five images over TLS).

    python -m bench.spot_acquire [--runs 100] [--steps 150]

Prints the poll thread's ``get_image`` round (five raw images over TLS, decode, upright
rotation, front stitching), the stitching alone, and the control loop's ``acquire`` stage
(which only reads the newest frame set: the poll runs while the previous step infers).
The fake renders its images with MuJoCo on the same two cores, inside the measured RPC.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def pct(values, q):
    return float(np.percentile(np.asarray(values), q))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--steps", type=int, default=150)
    args = parser.parse_args()
    os.environ.setdefault("BOSDYN_CLIENT_USERNAME", "user")
    os.environ.setdefault("BOSDYN_CLIENT_PASSWORD", "secret")

    from drivers.spot import SpotRobot
    from drivers.spot_images import FRONT_LEFT, FRONT_RIGHT
    from drivers.spot import SpotConfig
    from sim.spot_certs import make_certs
    from sim.spot_robot import SimulatedSpot

    with tempfile.TemporaryDirectory() as tmp:
        certs = make_certs(Path(tmp))
        with SimulatedSpot(certs) as spot:
            config = SpotConfig(hostname="127.0.0.1", port=spot.port, cert=str(certs.ca_cert), power_on_and_stand=False)
            robot = SpotRobot(config, poll_period_s=1.0)
            robot.connect()
            try:
                robot.wait_for_frames(5.0)
                rounds = []
                for _ in range(args.runs):
                    start = time.perf_counter()
                    robot.fetch_frames()
                    rounds.append((time.perf_counter() - start) * 1e3)
                responses = robot._image_client.get_image(robot._request(True))
                raw = {r.source.name: np.frombuffer(r.shot.image.data, np.uint8).reshape(r.shot.image.rows, r.shot.image.cols, 3)
                       for r in responses}
                stitch = []
                for _ in range(args.runs):
                    start = time.perf_counter()
                    robot._stitcher.stitch(raw[FRONT_LEFT], raw[FRONT_RIGHT])
                    stitch.append((time.perf_counter() - start) * 1e3)
                robot.poll_period_s = 1 / 15
                acquire = []
                for _ in range(args.steps):
                    start = time.perf_counter()
                    robot.latest_frames()
                    acquire.append((time.perf_counter() - start) * 1e3)
                    time.sleep(0.2)
            finally:
                robot.close()
    print(f"fake Spot on 127.0.0.1 over TLS, 5 cameras {raw[FRONT_LEFT].shape[1]}x{raw[FRONT_LEFT].shape[0]} RGB, "
          f"front view {config.front_size[1]}x{config.front_size[0]}")
    print(f"get_image round (RPC + fake's render + decode + rotate + stitch): p50 {statistics.median(rounds):.1f} ms, "
          f"p99 {pct(rounds, 99):.1f} ms ({args.runs} runs)")
    print(f"front stitching alone (2 x cv2.remap): p50 {statistics.median(stitch):.2f} ms, p99 {pct(stitch, 99):.2f} ms")
    print(f"loop acquire stage (newest frame set from the poll thread): p50 {statistics.median(acquire):.3f} ms, "
          f"p99 {pct(acquire, 99):.3f} ms ({args.steps} steps at 5 Hz)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
