"""One way to build the driver a command asks for: ``make_driver("mock" | "spot", ...)``.

``lm-run`` and ``lm-eval`` both call it, so a robot is reached the same way whichever tool drives
it. The settings come in as any object with the driver sections of configs/runtime.yaml
(``zenoh``, ``mock``, ``spot``): ``runtime.settings.RuntimeConfig`` has
them, and the drivers never import the runtime.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Protocol

from configs.errors import UserError
from drivers.base import RobotDriver
from drivers.mock import MockConfig, MockRobot
from drivers.spot import SpotConfig, SpotRobot
from drivers.zenoh_link import ZenohConfig
from drivers.zenoh_robot import ZenohRobot

ROBOTS = ("mock", "spot")


class DriverSettings(Protocol):
    """The sections of the runtime's config that drivers read."""

    @property
    def zenoh(self) -> ZenohConfig: ...

    @property
    def mock(self) -> MockConfig: ...

    @property
    def spot(self) -> SpotConfig: ...


def make_driver(robot: str, settings: DriverSettings, cameras: tuple[str, ...], *, connect: tuple[str, ...] = (),
                world: str | None = None, target_masks: bool = False, connect_timeout_s: float | None = None,
                credentials: Callable[[], tuple[str, str] | None] | None = None,
                say: Callable[[str], None] = lambda text: None, cameras_only: bool = False,
                mock_args: tuple[str, ...] = (), loop_period_s: float | None = None) -> RobotDriver:
    """The driver for ``robot``, not yet connected (``with driver:`` or ``driver.connect()``).

    - ``mock``: with ``connect`` endpoints, a running ``lm-mock-robot`` reached there; without,
      one started in a process of its own on ``world`` (default ``mock.world``; and its target masks with ``target_masks``),
      stopped when the driver closes; ``mock_args`` are more ``lm-mock-robot`` arguments.
    - ``spot``: a Spot through bosdyn-client (``cameras_only``: no e-stop, lease or power).

    ``connect_timeout_s`` (the mock's link) defaults to ``mock.start_timeout_s``; ``loop_period_s``,
    the control loop's period, makes Spot's heartbeat timeout at least three periods long.
    """
    if robot == "mock":
        timeout = settings.mock.start_timeout_s if connect_timeout_s is None else connect_timeout_s
        if connect:
            return ZenohRobot(dataclasses.replace(settings.zenoh, connect=tuple(connect)), cameras,
                              connect_timeout_s=timeout)
        mock = dataclasses.replace(settings.mock, start_timeout_s=timeout)
        return MockRobot(settings.zenoh, mock, cameras, world=world or mock.world, target_masks=target_masks, say=say,
                         extra_args=mock_args)
    if robot == "spot":
        return SpotRobot(settings.spot, credentials=credentials, say=say, cameras_only=cameras_only,
                         loop_period_s=loop_period_s)
    raise UserError(f"unknown robot {robot!r}: choose one of {', '.join(ROBOTS)}")
