"""The simulated robot in a thread of the test process, reached over Zenoh on loopback as lm-run reaches
it: frames, commands, resets, sim/info, and one expert episode scored by the evaluation."""

import dataclasses
import threading

import pytest

from drivers.base import VIEWS, Command, CommandMode
from drivers.mock import free_loopback_port
from drivers.zenoh_link import ZenohConfig
from drivers.zenoh_robot import ZenohRobot
from sim.evaluate import SimLink, evaluation_report, format_table, run_episode
from sim.expert import ExpertPolicy
from sim.mock_robot import Faults, SimulatedRobot, main, parse_fault
from sim.settings import SimConfig
from sim.world import load_world


@pytest.fixture
def simulated(tmp_path):
    """lm-mock-robot's loop, small images, on a free port; stopped and joined after the test."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    config = ZenohConfig(robot=f"test/{tmp_path.name}", listen=(endpoint,), connect=())
    made: list[SimulatedRobot] = []

    def serve():  # the renderer's GL context belongs to the thread that made it
        made.append(SimulatedRobot(config, (endpoint,), 15.0, (32, 32), (-0.6, 0.4, 0.5), world="map2"))
        made[0].run()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    driver = ZenohRobot(dataclasses.replace(config, listen=(), connect=(endpoint,)), VIEWS, connect_timeout_s=20)
    link = None
    try:
        driver.connect()
        link = SimLink(endpoint, config.robot)
        yield made[0], driver, link
    finally:
        driver.close()
        if link is not None:
            link.close()
        if made:
            made[0].running = False
        thread.join(10)


def test_it_publishes_every_view_renders_goal_views_and_moves_with_a_command(simulated):
    robot, driver, link = simulated
    assert driver.wait_for_frames(10.0)
    assert {f.image.shape for f in driver.latest_frames().frames.values()} == {(32, 32, 3)}
    goal = driver.goal_frames()
    assert set(goal.frames) == set(VIEWS)
    link.reset((0.0, 0.0, 0.0), 5.0)
    driver.send(Command(CommandMode.VELOCITY, 0.2, 0.0, 0.0, 0.5))
    import time

    time.sleep(0.8)  # the command lives 0.5 s: about 10 cm, then the robot stops by itself
    x, y, yaw = link.pose()
    assert 0.05 < x < 0.15 and abs(y) < 1e-6 and not link.state()["moving"]
    info = link.info()
    assert info["world"] == "MAP 2" and info["front_width_px"] == 32 and len(info["goal_pose"]) == 3


@pytest.mark.slow  # a whole episode in real time at 5 Hz: 3.6 s of the fast tier
def test_an_expert_episode_through_the_loop_is_scored(simulated):
    robot, driver, link = simulated
    config = SimConfig()
    info = link.info()
    goal = tuple(info["goal_pose"])
    policy = ExpertPolicy(goal, link.pose, config.expert)
    start = [s for s in load_world("map2").starts(goal, "test") if s.radius_m == 0.5 and s.heading_deg == 0][3]
    record = run_episode(policy, driver, link, config, start, goal)
    assert record.outcome == "reached" and record.score.strict and record.score.relaxed
    report = evaluation_report("MAP 2", "expert", [record], goal)
    assert report["summary"]["relaxed_pct"] == 100.0 and report["outcomes"] == {"reached": 1}
    assert "T-30 cm, R-10 deg" in format_table([report])


def test_faults_are_parsed_applied_and_cleared():
    assert parse_fault("drop_camera:left@3") == (3.0, "drop_camera:left")
    faults = Faults()
    for spec in ("stop_publishing", "delay:0.5", "drop_camera:left", "corrupt:front"):
        assert faults.apply(spec)
    assert faults.stop_publishing and faults.delay_s == 0.5 and faults.dropped == {"left"} and faults.corrupt == {"front"}
    assert faults.apply("die") is False
    faults.apply("clear")
    assert faults == Faults()
    with pytest.raises(ValueError, match="unknown fault"):
        faults.apply("explode")


@pytest.mark.parametrize("argv, message", [
    (["--start-pose", "1,2"], "is not x,y,yaw"),
    (["--image-size", "big"], "HEIGHTxWIDTH"),
    (["--world", "nowhere"], "neither one of map1"),
    (["--set", "mock.rate_hz=fast"], "mock.rate_hz must be a number"),
    (["--rate", "-1"], "mock.rate_hz must be in (0, 120] Hz, not -1.0"),
    (["--robot", "a/**"], "zenoh.robot must be a concrete key"),
    (["--fault", "die@nan"], "the time after @ must be seconds in [0, 86400]"),
    (["--set", "zenoh.stop_ttl_s=-1"], "zenoh.stop_ttl_s must be in (0, 5] s"),
])
def test_bad_arguments_are_one_line_and_exit_2(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err
    assert len(err.splitlines()) == 1 and err.startswith("lm-mock-robot: error: ") and len(err) <= 300


def test_mask_noise_perturbs_the_published_masks_but_never_drops_the_goals():
    from drivers.base import target_stream
    from sim.mask_noise import MaskNoiseConfig

    noise = MaskNoiseConfig(enabled=True, max_morph_px=0, drop_view_p=1.0, false_blob_p=0.0)
    robot = SimulatedRobot(ZenohConfig(robot="test/noise"), ("tcp/127.0.0.1:1",), 15.0, (48, 48), (0.3, 0.0, 0.0),
                           world="map2", target_masks=True, mask_noise=noise)
    try:
        current = robot.rendered(0.3, 0.0, 0.0)
        goal = robot.rendered(*robot.goal_pose, goal=True)
    finally:
        robot.renderer.close()
    assert not current[target_stream("front")].any()  # every view dropped
    assert goal[target_stream("front")].any()  # the goal still shows the chair
