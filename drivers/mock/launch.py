"""Start ``lm-mock-robot`` as a subprocess on a free loopback port, and always stop it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class MockRobotProcess:
    """``with MockRobotProcess(...) as mock: mock.endpoint`` -> a running mock robot."""

    def __init__(self, robot: str = "lastmeter/mock", rate_hz: float = 15.0,
                 image_size: tuple[int, int] = (224, 224), start_pose: tuple[float, float, float] | None = None,
                 faults: list[str] | None = None, extra_args: list[str] | None = None, world: str = "map1",
                 log_file: str | Path | None = None) -> None:
        self.port = free_loopback_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.robot = robot
        args = [sys.executable, "-m", "drivers.mock.robot", "--listen", self.endpoint, "--robot", robot,
                "--rate", str(rate_hz), "--image-size", f"{image_size[0]}x{image_size[1]}", "--world", world]
        if start_pose is not None:
            args.append("--start-pose=" + ",".join(str(v) for v in start_pose))  # "=": it may start with "-"
        for fault in faults or []:
            args += ["--fault", fault]
        self.args = args + list(extra_args or [])
        self.log_file = log_file
        self.process: subprocess.Popen | None = None

    def start(self) -> "MockRobotProcess":
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        if self.log_file is None:
            handle, name = tempfile.mkstemp(prefix="lm-mock-robot-", suffix=".log")
            os.close(handle)
            self.log_file = name
        with open(self.log_file, "w") as log:
            self.process = subprocess.Popen(self.args, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env)
        return self

    def failure(self) -> str | None:
        """Why the mock exited, from the last line of its log; None while it runs."""
        if self.alive or self.process is None:
            return None
        lines = Path(self.log_file).read_text().strip().splitlines() if self.log_file else []
        return f"lm-mock-robot exited with code {self.process.returncode}" + (f": {lines[-1]}" if lines else "")

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill(self) -> None:
        if self.alive:
            self.process.kill()
            self.process.wait(5)

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)

    def __enter__(self) -> "MockRobotProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
