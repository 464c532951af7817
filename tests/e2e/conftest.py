"""Real Zenoh on 127.0.0.1 against ``lm-mock-robot`` in a subprocess."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from drivers.mock import MockRobotProcess
from drivers.zenoh_link import CommandMessage, Keys, ZenohConfig, open_session
from drivers.zenoh_robot import ZenohRobot
from runtime.loop import ControlLoop
from runtime.policy import Policy
from runtime.settings import InferenceConfig, RuntimeConfig

FORWARD = np.array([[0, 0, 9.0], [0, 9.0, 0], [0, 9.0, 0]])  # class (2, 1, 1): drive forward
STOP = np.array([[0, 9.0, 0]] * 3)


@dataclass
class Received:
    message: CommandMessage
    received_s: float


class Observer:
    """A third Zenoh peer that watches the mock's commands and pose, and injects faults."""

    def __init__(self, endpoint: str, robot: str) -> None:
        import zenoh

        from drivers.mock import free_loopback_port

        self.keys = Keys(robot)
        # Zenoh peers do not forward for each other: the runtime connects to this endpoint too.
        self.endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
        self.session = open_session(ZenohConfig(robot=robot, connect=(endpoint,), listen=(self.endpoint,)))
        self._commands = self.session.declare_subscriber(self.keys.cmd_vel, zenoh.handlers.FifoChannel(100000))
        self._pose = self.session.declare_subscriber(self.keys.pose, zenoh.handlers.RingChannel(1))
        self.received: list[Received] = []
        self._last_state = None

    def drain(self) -> list[Received]:
        while (sample := self._commands.try_recv()) is not None:
            self.received.append(Received(CommandMessage.decode(sample.payload.to_bytes()), time.time()))
        return self.received

    def state(self, timeout_s: float = 5.0) -> dict:
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            sample = self._pose.try_recv()
            if sample is not None:
                self._last_state = json.loads(sample.payload.to_bytes())
                return self._last_state
            time.sleep(0.01)
        raise TimeoutError("the mock robot published no pose")

    def fault(self, spec: str) -> float:
        stamp = time.time()
        self.session.put(self.keys.fault, spec.encode())
        return stamp

    def close(self) -> None:
        for entity in (self._commands, self._pose):
            entity.undeclare()
        self.session.close()


class ScriptedPolicy:
    """The real bundle runs every step, but the test decides the logits (a random net may not move)."""

    def __init__(self, policy: Policy, logits=FORWARD) -> None:
        self.policy = policy
        self.logits = logits
        self.delay_s = 0.0

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def infer(self, views):
        self.policy.infer(views)
        if self.delay_s:
            time.sleep(self.delay_s)
        return np.asarray(self.logits, dtype=np.float32)[None]


@pytest.fixture
def mock_robot(tmp_path):
    robot = f"test/{tmp_path.name}"
    with MockRobotProcess(robot=robot, rate_hz=15.0, log_file=tmp_path / "mock.log") as mock:
        yield mock


@pytest.fixture
def observer(mock_robot):
    obs = Observer(mock_robot.endpoint, mock_robot.robot)
    yield obs
    obs.close()


@pytest.fixture
def tiny_policy_loaded(tiny_bundle):
    return Policy.load(tiny_bundle, InferenceConfig(warmup_runs=1))


def runtime_config(mock, observer=None, **sections) -> RuntimeConfig:
    import dataclasses

    config = RuntimeConfig()
    endpoints = (mock.endpoint,) + ((observer.endpoint,) if observer else ())
    config = dataclasses.replace(config, zenoh=dataclasses.replace(config.zenoh, robot=mock.robot, connect=endpoints))
    for name, values in sections.items():
        config = dataclasses.replace(config, **{name: dataclasses.replace(getattr(config, name), **values)})
    return config


class LoopRun:
    """Runs a ControlLoop against the mock in a thread, so the test can inject faults meanwhile."""

    def __init__(self, policy, mock, config: RuntimeConfig) -> None:
        self.driver = ZenohRobot(config.zenoh, policy.views, connect_timeout_s=20)
        self.driver.connect()
        self.driver.wait_for_frames(10.0)
        goal = self.driver.goal_frames()
        policy.set_goal({v: f.image for v, f in goal.frames.items()})
        self.loop = ControlLoop(policy, self.driver, config)
        self.result = None
        self.error = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        try:
            self.result = self.loop.run()
        except BaseException as exc:  # noqa: BLE001
            self.error = exc

    def __enter__(self):
        self.thread.start()
        return self

    def wait(self, timeout_s: float = 30.0):
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), "the loop did not end"
        if self.error:
            raise self.error
        return self.result

    def __exit__(self, *exc):
        self.loop.request_stop("test over")
        self.thread.join(10)
        self.driver.close()
