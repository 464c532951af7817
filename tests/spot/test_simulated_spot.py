"""``lm-mock-robot --spot``: a simulated Spot started by one command, driven by ``lm-run --robot spot`` unchanged."""

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sim.spot_robot import main

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("flags, says", [
    (["--port", "70000"], "argument --port: 70000 is outside [0, 65,535]"),
    (["--clock-skew", "nan"], "--clock-skew nan must be seconds"),
    (["--image-size", "big"], "--image-size 'big' is not HEIGHTxWIDTH"),
    (["--start", "1,2"], "--start '1,2' is not R,A,O"),
    (["--world", "map9"], "map9"),
])
def test_bad_flags_are_one_line_before_anything_serves(capsys, flags, says):
    try:
        code = main(flags)
    except SystemExit as exit_info:  # argparse's own one line
        code = exit_info.code
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]  # argparse's usage may stand above its one error line
    assert code == 2 and says in last and last.startswith("lm-mock-robot --spot: error: ") and "Traceback" not in err, err


@pytest.mark.slow
def test_one_command_starts_it_and_lm_run_drives_it_through_bosdyn_client(tmp_path):
    env = {**os.environ, "BOSDYN_CLIENT_USERNAME": "user", "BOSDYN_CLIENT_PASSWORD": "secret", "HOME": str(tmp_path)}
    spot = subprocess.Popen([sys.executable, "-m", "sim.mock_robot", "--spot", "--world", "map5", "--image-size", "240x320",
                             "--rgb",  # the shipped bundle's segmenter learnt colour renders (greyscale is the default)
                             "--certs", str(tmp_path / "certs"), "--goal-out", str(tmp_path / "goal")],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        said = spot.stdout.readline()
        port = re.search(r"--port (\d+)", said)
        assert port, said + spot.stderr.read() if spot.poll() is not None else said
        assert sorted(p.name for p in (tmp_path / "goal").iterdir()) == ["back.png", "front.png", "left.png", "right.png"]
        run = subprocess.run([sys.executable, "-m", "runtime.cli", "--robot", "spot", "--hostname", "127.0.0.1",
                              "--port", port.group(1), "--cert", str(tmp_path / "certs" / "ca.crt"),
                              "--goal", str(tmp_path / "goal"), "--model", "builtin:object-centric", "--steps", "8"],
                             cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-2000:]
        assert "lease returned" in run.stderr and "8 steps" in run.stdout
        assert "cameras: RGB" in run.stderr
        # the shipped bundle was trained on the mock's cameras: its features use the robot's own calibration
        assert "the features use the robot's own camera calibration, which differs from the bundle's mock rig" in run.stderr
    finally:
        spot.send_signal(signal.SIGTERM)
        assert spot.wait(15) == 0


@pytest.mark.slow
def test_lm_eval_through_the_spot_driver_scores_the_expert_as_the_harness_check(tmp_path, capsys):
    from sim.eval_cli import main as lm_eval

    assert lm_eval(["--robot", "spot", "--world", "map5", "--expert", "--episodes", "2", "--spot-image-size", "240x320",
                    "--out", str(tmp_path / "eval"), "-q"]) == 0
    import json

    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert report["robot"] == "spot" and report["spot_cameras"] == "greyscale 240x320"
    assert report["summary"]["episodes"] == 2 and report["summary"]["relaxed_pct"] == 100.0
    # the robot's own record of each episode: it ended stopped, the lease went back, and nothing
    # moved it after its stop
    assert report["loop"]["robot"] == {"episodes": 2, "ended_stopped": 2, "lease_returned": 2, "velocity_after_stop": 0}
    assert all(e["checks"]["lease_returned"] for e in report["episodes"])
    assert report["loop"]["steps"] == sum(e["steps"] for e in report["episodes"])
    assert report["loop"]["command_ms"]["p99"] > 0 and report["loop"]["frame_age_ms"]["p99"] > 0
    out = capsys.readouterr().out
    assert "deadline misses" in out and "lease returned after 2/2" in out


@pytest.mark.parametrize("flags, says", [
    (["--rgb"], "--rgb and --spot-image-size choose the simulated Spot's cameras: use them with --robot spot"),
    (["--robot", "spot", "--spot-image-size", "huge"], "--spot-image-size 'huge' is not HEIGHTxWIDTH"),
])
def test_lm_evals_spot_flags_are_checked_before_anything_starts(capsys, tmp_path, flags, says):
    from sim.eval_cli import main as lm_eval

    assert lm_eval(["--world", "map5", "--expert", "--out", str(tmp_path / "e"), *flags]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err and not (tmp_path / "e").exists()


def test_lm_eval_through_spot_refuses_the_simulators_masks(capsys, tmp_path):
    from sim.eval_cli import main as lm_eval

    assert lm_eval(["--robot", "spot", "--world", "map5", "--model", "builtin:object-centric", "--set",
                    "grounding.source=oracle", "--out", str(tmp_path / "e"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "--robot spot has no simulator masks" in err and "Traceback" not in err


def test_a_simulated_spot_in_a_randomised_world_shows_the_room_lm_collect_records_there(certs):
    """lm-eval --robot spot --world random:SEED drives the same room, chair and clutter that
    lm-collect --rig spot recorded in that world (and lm-label's stand-in renders)."""
    import numpy as np

    from sim.procedural import RandomWorld
    from sim.spot_rig import SpotCameras, spot_world_renderer
    from sim.spot_robot import SimulatedSpot, SpotState
    from sim.world import load_world

    seed = 5_400_007
    with SimulatedSpot(certs, SpotState(image_size=(48, 64)), load_world(f"random:{seed}")) as spot:
        assert np.allclose(spot.target_pose, RandomWorld.sample(seed).target_pose, atol=1e-6)
        pose = spot.goal_pose
        seen = spot.views_at(pose)
    rig = SpotCameras((48, 64), greyscale=False).rig()
    recorded = rig.views(spot_world_renderer(rig, f"random:{seed}"), *pose)
    assert sorted(seen) == sorted(recorded)
    for view in seen:
        np.testing.assert_array_equal(seen[view], recorded[view])
    elsewhere = rig.views(spot_world_renderer(rig, f"random:{seed + 1}"), *pose)
    assert any(not np.array_equal(seen[view], elsewhere[view]) for view in seen)
