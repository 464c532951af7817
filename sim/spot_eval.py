"""``lm-eval --robot spot``: every episode through the Spot driver, over bosdyn-client, against a
simulated Spot (``sim/spot_robot.py``) in the evaluation's world.

The runtime side is exactly ``lm-run --robot spot``'s: ``drivers/spot.py`` (TLS, time sync, e-stop,
lease, power, stand, the five cameras stitched into four views, commands with end times on the
robot's clock), the loop and the supervisor. What only a simulator can do, it does through this
module's ``SpotSimLink``, a Python handle on the simulated robot in this process and never an RPC a
real Spot serves: put the body at an episode's start, read its true pose, render the goal views
and the front view's target mask for the centre-of-mass criterion.
"""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
import time
from pathlib import Path

from sim.kinematics import Pose
from sim.metrics import mask_centre_of_mass
from sim.spot_certs import make_certs
from sim.spot_robot import SimulatedSpot, SpotState


class SpotSimLink:
    """The evaluation's side channel to a simulated Spot: the interface of ``sim.evaluate.SimLink``."""

    def __init__(self, spot: SimulatedSpot) -> None:
        self.spot = spot
        self._goal_com = self._front_com(spot.goal_pose)
        self._episode_commands = self._episode_leases = 0  # where this episode's records begin

    def _front_com(self, pose) -> list[float] | None:
        masks = self.spot.on_render_thread(self.spot.rig.target_masks, self.spot.renderer, *pose)
        return mask_centre_of_mass(masks["front"])

    def pose(self) -> tuple[float, float, float]:
        state = self.spot.state
        with self.spot.servicers.lock:
            state.body.advance(state.robot_now())
            pose = state.body.pose
            return pose.x, pose.y, pose.yaw

    def reset(self, pose: tuple[float, float, float], timeout_s: float) -> float:
        """Put the body at ``pose``, stopped; returns our clock's time once it is there."""
        with self.spot.servicers.lock:
            self.spot.state.body.stop()
            self.spot.state.body.pose = Pose(*pose)
            self._episode_commands, self._episode_leases = len(self.spot.state.commands), len(self.spot.state.lease_log)
        return time.time()

    def episode_checks(self) -> dict:
        """What the robot itself recorded of the episode since its reset: whether it ended stopped
        with the lease returned, and the velocity commands it accepted after its last stop (none
        should be: a stop is final for the episode)."""
        with self.spot.servicers.lock:
            commands = self.spot.state.commands[self._episode_commands:]
            leases = self.spot.state.lease_log[self._episode_leases:]
            holder = self.spot.state.lease_holder
        stops = [i for i, c in enumerate(commands) if c.kind == "stop" and c.accepted]
        after = commands[stops[-1] + 1:] if stops else commands
        return {"stopped": bool(stops), "lease_returned": holder is None and bool(leases) and leases[-1][0] == "returned",
                "velocity_after_stop": sum(c.accepted and c.kind in ("velocity", "trajectory") for c in after)}

    def info(self) -> dict:
        pose = self.pose()
        return {"pose": list(pose), "goal_pose": list(self.spot.goal_pose), "target_pose": list(self.spot.target_pose),
                "front_com_px": self._front_com(pose),
                "goal_front_com_px": self._goal_com, "front_width_px": self.spot.rig.stitcher.output_size[1]}

    def goal_views(self) -> dict:
        """The goal views as the driver would make them at the goal pose (what --record-goal saves)."""
        return self.spot.views_at(self.spot.goal_pose)

    def close(self) -> None:
        pass


@contextlib.contextmanager
def simulated_spot(world, config, rgb: bool, image_size: tuple[int, int], clock_skew_s: float = 3.25):
    """(driver settings reaching it, the robot): a simulated Spot on 127.0.0.1 in ``world`` with a
    certificate of its own, for as long as the block runs."""
    with tempfile.TemporaryDirectory(prefix="lastmeter-spot-eval-") as tmp:
        certs = make_certs(Path(tmp))
        state = SpotState(greyscale_only=not rgb, image_size=image_size, clock_skew_s=clock_skew_s)
        with SimulatedSpot(certs, state, world) as spot:
            spot_settings = dataclasses.replace(config.spot, hostname="127.0.0.1", port=spot.port,
                                                cert=str(certs.ca_cert))
            yield dataclasses.replace(config, spot=spot_settings), spot
