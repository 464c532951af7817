"""Latency of one 640x480 camera frame over Zenoh on loopback: plain TCP beside TLS (+ user/password).

    python -m bench.zenoh_tls [--frames 200] [--rate 15]

Two sessions in this process, a listening "robot" that publishes frames as lm-mock-robot does
(raw RGB, 921,600 bytes, attachment with seq and stamp) and a connecting "runtime" that receives
them; the time from ``put`` to the subscriber's callback is measured per frame, first over
tcp/127.0.0.1, then over tls/127.0.0.1 with a CA and certificates made here with openssl and
user/password authentication. Prints p50/p99/max of each and the ratio of the medians.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def make_pki(root: Path) -> None:
    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=root, check=True, capture_output=True)

    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.crt", "-days", "1",
            "-subj", "/CN=bench CA")
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "robot.key", "-out", "robot.csr", "-subj", "/CN=robot")
    (root / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    openssl("x509", "-req", "-in", "robot.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", "robot.crt", "-days", "1", "-extfile", "san.ext")
    (root / "users.txt").write_text("runtime:bench\n")


def measure(robot_config, runtime_config, frames: int, rate_hz: float) -> np.ndarray:
    """Put-to-callback latencies (ms) of ``frames`` frames from the robot's session to the runtime's."""
    import zenoh

    from drivers.zenoh_link import Keys, encode_frame, open_session

    keys = Keys(robot_config.robot)
    image = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    sent: dict[int, float] = {}
    latencies: list[float] = []
    done = threading.Event()

    def on_frame(sample) -> None:
        import json

        seq = json.loads(sample.attachment.to_bytes())["seq"]
        if seq in sent:
            latencies.append((time.perf_counter() - sent[seq]) * 1e3)
            if len(latencies) >= frames:
                done.set()

    robot = open_session(robot_config)
    runtime = open_session(runtime_config)
    publisher = subscriber = None
    try:
        publisher = robot.declare_publisher(keys.image("front"), congestion_control=zenoh.CongestionControl.BLOCK)
        subscriber = runtime.declare_subscriber(keys.image("front"), on_frame)
        time.sleep(1.0)  # linked and the subscription known to the publisher
        for seq in range(frames + 20):  # 20 to warm up
            payload, attachment = encode_frame(image, seq, time.time())
            if seq >= 20:
                sent[seq] = time.perf_counter()
            publisher.put(payload, attachment=attachment)
            time.sleep(1.0 / rate_hz)
        done.wait(10.0)
    finally:
        for entity in (subscriber, publisher):
            if entity is not None:
                entity.undeclare()
        runtime.close()
        robot.close()
    return np.asarray(latencies)


def main() -> int:
    from drivers.mock import free_loopback_port
    from drivers.zenoh_link import ZenohConfig

    parser = argparse.ArgumentParser(prog="python -m bench.zenoh_tls", description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--rate", type=float, default=15.0, help="frames per second (the mock's camera rate)")
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory(prefix="lastmeter-tls-") as tmp:
        root = Path(tmp)
        make_pki(root)
        os.environ["LASTMETER_ZENOH_PASSWORD"] = "bench"
        for name in ("tcp", "tls"):
            endpoint = f"{name}/127.0.0.1:{free_loopback_port()}"
            secure = {"tls_root_ca": str(root / "ca.crt")} if name == "tls" else {}
            robot = ZenohConfig(robot="bench/tls", listen=(endpoint,), connect=(), **secure,
                                **({"tls_certificate": str(root / "robot.crt"), "tls_private_key": str(root / "robot.key"),
                                    "users_file": str(root / "users.txt")} if name == "tls" else {}))
            runtime = ZenohConfig(robot="bench/tls", connect=(endpoint,), **secure,
                                  **({"user": "runtime"} if name == "tls" else {}))
            results[name] = measure(robot, runtime, args.frames, args.rate)
    print(f"one 640x480 rgb8 frame (921,600 bytes) put -> subscriber, loopback, {args.frames} frames at {args.rate:g} Hz:")
    for name, values in results.items():
        label = "tcp" if name == "tcp" else "tls + user/password"
        print(f"  {label:20s} p50 {np.percentile(values, 50):6.2f} ms  p99 {np.percentile(values, 99):6.2f} ms  "
              f"max {values.max():6.2f} ms  ({len(values)} frames)")
    print(f"  tls / tcp median: {np.percentile(results['tls'], 50) / np.percentile(results['tcp'], 50):.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
