import math

from sim.expert import expert_classes, simulate_expert
from sim.metrics import STRICT, pose_error
from sim.settings import ExpertConfig, SimConfig


def test_the_expert_steers_by_the_sign_of_the_body_frame_offset():
    config = ExpertConfig(deadband_m=0.05, deadband_deg=4.0)
    assert expert_classes((0, 0, 0), (1, 0, 0), config) == (2, 1, 1)  # ahead: forward
    assert expert_classes((0, 0, math.pi / 2), (1, 0, math.pi / 2), config) == (1, 0, 1)  # to the right
    assert expert_classes((0, 0, 0), (0, 0, math.radians(30)), config) == (1, 1, 2)  # turn left
    assert expert_classes((0, 0, 0), (0.04, -0.04, math.radians(3)), config) == (1, 1, 1)  # inside: stop


def test_the_expert_reaches_every_test_start_within_the_strict_tolerance():
    from sim.world import load_world

    config = SimConfig()
    goal = (0.3, 0.0, 0.0)
    for start in load_world("map2").starts(goal, "test"):
        path = simulate_expert(start.pose, goal, config)
        assert pose_error(path[-1], goal).within(STRICT), start.label
        assert len(path) < 200
