"""``lm-run --robot spot`` and the control loop against the fake Spot: motion, faults, kills."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from drivers.spot import SpotRobot
from runtime.loop import ControlLoop
from runtime.policy import Policy
from runtime.settings import InferenceConfig, RuntimeConfig
from tests.e2e.conftest import ScriptedPolicy
from tests.spot.conftest import spot_config

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run_loop(fake_spot, certs, tiny_bundle, steps, during=None, budget_ms=0.0, **spot_overrides):
    policy = ScriptedPolicy(Policy.load(tiny_bundle, InferenceConfig(warmup_runs=1)))
    config = RuntimeConfig()
    config = dataclasses.replace(config, loop=dataclasses.replace(config.loop, max_steps=steps, budget_ms=budget_ms))
    robot = SpotRobot(spot_config(fake_spot, certs, **spot_overrides))
    robot.connect()
    try:
        assert robot.wait_for_frames(5.0)
        policy.set_goal({v: f.image for v, f in robot.latest_frames().frames.items()})
        loop = ControlLoop(policy, robot, config)
        if during:
            threading.Timer(1.0, during).start()
        return loop.run()
    finally:
        robot.stop()
        robot.close()


def test_a_run_moves_the_robot_with_ttl_commands_then_stops_and_returns_the_lease(fake_spot, certs, credentials, tiny_bundle):
    start = (fake_spot.state.body.pose.x, fake_spot.state.body.pose.y)
    # A budget of several periods: on a loaded machine one slow step would hold the robot once,
    # which is right, but this test is about the commands of a run without holds.
    result = run_loop(fake_spot, certs, tiny_bundle, steps=8, budget_ms=2000.0)
    assert result.outcome == "max_steps" and result.safety_stops == {}
    velocity = [c for c in fake_spot.state.commands if c.kind == "velocity"]
    assert len(velocity) == 8 and all(c.accepted for c in velocity)
    # In the robot's clock (3.25 s ahead of ours: a local end time would lie seconds in the past)
    # and at most the TTL ahead of the command's arrival; how much of the TTL the RPC's transit
    # used depends on the machine's load, not on the driver.
    assert all(0 < c.end_time_s - c.robot_time_s <= 0.61 for c in velocity)
    after_last_move = [c.kind for c in fake_spot.state.commands[fake_spot.state.commands.index(velocity[-1]) + 1:]]
    assert after_last_move[0] == "stop"
    assert fake_spot.state.lease_holder is None
    pose = fake_spot.state.body.pose
    assert abs(pose.x - start[0]) + abs(pose.y - start[1]) > 0.1


@pytest.fixture(scope="module")
def segmenter_bundle(tmp_path_factory):
    """A geometry bundle of the mock's rig with its own (random, tiny) segmenter: masks from images."""
    import torch

    from export.bundle import export_bundle
    from export.settings import ExportConfig, SegmenterExportConfig
    from policy.config import PolicyConfig
    from policy.model import build_policy
    from policy.segmenter import Segmenter, SegmenterConfig
    from sim.rig import mock_geometry_spec

    torch.manual_seed(0)
    spec = mock_geometry_spec()
    head = build_policy(PolicyConfig(encoder="geometry", geometry=spec, views=spec.views, hidden_dim=32, decoder_layers=3))
    segmenter = Segmenter(SegmenterConfig(widths=(4, 8, 8, 8, 8), input_size=(64, 64))).eval()
    with torch.no_grad():
        segmenter.classifier.bias.fill_(0.0)  # about half of every view is "the target": found everywhere
    out = tmp_path_factory.mktemp("spot-segmenter") / "bundle"
    export_bundle(head, out, ExportConfig(segmenter=SegmenterExportConfig(try_int8=False)), segmenter=segmenter)
    return out


def test_a_geometry_bundle_segments_spots_own_views_and_drives_it(fake_spot, certs, credentials, segmenter_bundle):
    from runtime.geometry_policy import GeometryPolicy

    policy = GeometryPolicy.load(segmenter_bundle, InferenceConfig(warmup_runs=1))
    assert policy.config.source == "segmenter" and policy.streams == ("front", "left", "right", "back")
    config = RuntimeConfig()
    config = dataclasses.replace(config, loop=dataclasses.replace(config.loop, max_steps=6, budget_ms=2000.0))
    robot = SpotRobot(spot_config(fake_spot, certs))
    robot.connect()
    try:
        assert robot.wait_for_frames(5.0)
        frames = {v: f.image for v, f in robot.latest_frames().frames.items()}
        policy.set_goal(frames, "chair")
        assert policy.masks == {} and all(policy.prepare(frames)[v].shape == frames[v].shape[:2] for v in policy.views)
        result = ControlLoop(policy, robot, config).run()
    finally:
        robot.stop()
        robot.close()
    assert result.outcome in ("max_steps", "reached") and result.safety_stops == {}
    kinds = [c.kind for c in fake_spot.state.commands]
    assert "stop" in kinds and fake_spot.state.lease_holder is None
    assert all(c.accepted and 0 < c.end_time_s - c.robot_time_s <= 0.61 for c in fake_spot.state.commands if c.kind == "velocity")


@pytest.mark.parametrize("fault, reason", [("image_error", "frame_invalid"), ("stale_images_s", "frame_stale")])
def test_an_image_fault_stops_the_robot(fake_spot, certs, credentials, tiny_bundle, fault, reason):
    def inject():
        setattr(fake_spot.state, fault, True if fault == "image_error" else 1.0)

    result = run_loop(fake_spot, certs, tiny_bundle, steps=12, during=inject)
    assert reason in result.safety_stops
    kinds = [c.kind for c in fake_spot.state.commands]
    last_velocity = max(i for i, k in enumerate(kinds) if k == "velocity")
    assert "stop" in kinds[last_velocity:]


def test_an_estopped_robot_is_refused_before_anything_moves(fake_spot, certs, credentials):
    fake_spot.state.estop_cut = True
    fake_spot.state.estop_endpoint = "someone-else"
    fake_spot.state.estop_last_checkin = time.time()
    from drivers.base import PersistentDriverError

    robot = SpotRobot(spot_config(fake_spot, certs, use_estop=False))
    with pytest.raises(PersistentDriverError, match="e-stopped"):
        robot.connect()
    assert fake_spot.state.commands == []


def lm_run_spot(fake_spot, certs, *args):
    env = {**os.environ, "BOSDYN_CLIENT_USERNAME": "user", "BOSDYN_CLIENT_PASSWORD": "secret"}
    return subprocess.Popen(
        [sys.executable, "-m", "runtime.cli", "--robot", "spot", "--hostname", "127.0.0.1", "--port", str(fake_spot.port),
         "--cert", str(certs.ca_cert), "--set", "spot.estop_timeout_s=1.0", *map(str, args)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def test_record_goal_then_run_prints_each_start_up_step(fake_spot, certs, tiny_bundle, tmp_path):
    record = lm_run_spot(fake_spot, certs, "--record-goal", tmp_path / "goal")
    out, err = record.communicate(timeout=60)
    assert record.returncode == 0, err
    assert sorted(p.name for p in (tmp_path / "goal").iterdir()) == ["back.png", "front.png", "left.png", "right.png"]
    assert fake_spot.state.commands == [] and fake_spot.state.lease_holder is None  # recording moves nothing

    run = lm_run_spot(fake_spot, certs, "--goal", tmp_path / "goal", "--model", tiny_bundle, "--steps", 5)
    out, err = run.communicate(timeout=60)
    assert run.returncode == 0, err
    for step in ("connecting", "time synced", "e-stop", "acquiring the lease", "powering on", "standing", "lease returned"):
        assert step in err, err
    assert "5 steps" in out
    assert fake_spot.state.lease_holder is None and not fake_spot.state.powered


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "stopped"])
def test_a_dead_or_frozen_runtime_lets_the_estop_time_out_and_cut_power(fake_spot, certs, tiny_bundle, tmp_path, sig):
    from runtime.goal import save_goal_dir
    import numpy as np

    save_goal_dir({v: np.zeros((64, 64, 3), np.uint8) for v in ("front", "left", "right", "back")}, tmp_path / "goal")
    process = lm_run_spot(fake_spot, certs, "--goal", tmp_path / "goal", "--model", tiny_bundle, "--steps", 1000)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not any(c.kind == "velocity" for c in fake_spot.state.commands):
            time.sleep(0.05)
        assert fake_spot.state.powered
        process.send_signal(sig)
        if sig == signal.SIGKILL:
            process.wait(5)
        killed = time.time()
        while time.time() - killed < 3 and not fake_spot.estop_cut:
            time.sleep(0.05)
        assert fake_spot.estop_cut and not fake_spot.state.powered
        assert time.time() - killed <= 1.0 + 0.6  # the 1 s e-stop timeout, plus check-in slack
        assert not fake_spot.state.body.moving
    finally:
        process.kill()


def test_a_lease_held_elsewhere_is_a_one_line_error(fake_spot, certs, tiny_bundle, tmp_path):
    from runtime.goal import save_goal_dir
    import numpy as np

    save_goal_dir({v: np.zeros((64, 64, 3), np.uint8) for v in ("front", "left", "right", "back")}, tmp_path / "goal")
    fake_spot.state.lease_holder = "tablet"
    process = lm_run_spot(fake_spot, certs, "--goal", tmp_path / "goal", "--model", tiny_bundle)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 1
    errors = [line for line in err.splitlines() if "error" in line]
    assert len(errors) == 1 and "--take-lease" in errors[0] and "Traceback" not in err
    assert not any(c.kind == "velocity" for c in fake_spot.state.commands)


def press_estop(spot):
    spot.state.estop_cut, spot.state.powered = True, False


def revoke_lease(spot):
    with spot.servicers.lock:
        spot.state.lease_holder = "tablet"  # another client took the lease: ours is now an older one
        spot.state.lease_sequence += 1


def go_silent(spot):
    spot.state.silent_s = 3.0


def moving_lm_run(spot, certs, bundle, tmp_path, steps: int):
    """``lm-run --robot spot`` for ``steps`` steps with a report, once the robot has taken its first
    velocity command: (the process, the report's path)."""
    from runtime.goal import save_goal_dir
    import numpy as np

    save_goal_dir({v: np.zeros((64, 64, 3), np.uint8) for v in ("front", "left", "right", "back")}, tmp_path / "goal")
    report = tmp_path / "report.json"
    process = lm_run_spot(spot, certs, "--goal", tmp_path / "goal", "--model", bundle, "--steps", steps, "--report", report)
    deadline = time.time() + 60
    while time.time() < deadline and not any(c.kind == "velocity" for c in spot.state.commands):
        time.sleep(0.05)
    return process, report


@pytest.mark.parametrize("fault, says", [
    (press_estop, "robot_command failed"),
    (revoke_lease, "robot_command failed"),
    (go_silent, "TimedOutError"),
    (lambda spot: spot.inject("power_off"), "NotPoweredOnError"),
], ids=["estop-pressed", "lease-revoked", "robot-silent", "power-lost"])
def test_a_fault_mid_run_ends_it_with_a_one_line_reason_and_a_written_report(fake_spot, certs, tiny_bundle, tmp_path, fault, says):
    process, report = moving_lm_run(fake_spot, certs, tiny_bundle, tmp_path, 1000)
    try:
        fault(fake_spot)
        faulted = len(fake_spot.state.commands)
        out, err = process.communicate(timeout=90)
    finally:
        process.kill()
    assert process.returncode == 1, err
    assert "Traceback" not in err
    data = json.loads(report.read_text())
    assert data["outcome"] == "aborted" and says in data["reason"], data["reason"]
    assert data["reason"] in out  # the report printed names why it ended
    # nothing moved the robot after the fault
    assert not any(c.kind == "velocity" and c.accepted for c in fake_spot.state.commands[faulted + 1:])


@pytest.mark.parametrize("fault", ["image_slow:0.6", "clock_jump:-10", "clock_jump:2"],
                         ids=["images-late", "clock-jumps-back", "clock-jumps-ahead"])
def test_frames_from_a_wrong_clock_or_too_late_hold_the_robot(fake_spot, certs, tiny_bundle, tmp_path, fault):
    """Images 0.6 s late, or stamped by a robot clock that jumped (10 s back: stale; 2 s ahead: from
    the future, until time sync catches up, and then commands whose end time has passed): the robot
    is held, or the run ends; no velocity command is accepted once the fault has reached the loop."""
    process, report = moving_lm_run(fake_spot, certs, tiny_bundle, tmp_path, 40)
    try:
        fake_spot.inject(fault)
        time.sleep(1.0)  # frames already on their way may still be fresh
        settled = len(fake_spot.state.commands)
        out, err = process.communicate(timeout=90)
    finally:
        process.kill()
    data = json.loads(report.read_text())
    held = sum(data["safety_stops"].get(k, 0) for k in ("frame_stale", "frame_invalid"))
    assert "Traceback" not in err and (held > 0 or data["outcome"] == "aborted"), (data, err[-1500:])
    assert not any(c.kind == "velocity" and c.accepted for c in fake_spot.state.commands[settled:])

