"""``lm-run --mock`` as a user runs it: a process, a report, signals, a kill, bad input."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
REPORT_KEYS = {"steps", "loop_hz", "latency_ms", "deadline_misses", "safety_stops", "provider", "model"}
STAGES = {"acquire", "preprocess", "infer", "command", "total", "frame_age"}


def lm_run(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "runtime.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=kwargs.pop("timeout", 120), **kwargs)


def start_lm_run(*args):
    return subprocess.Popen([sys.executable, "-m", "runtime.cli", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_until(predicate, timeout_s):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def test_lm_run_mock_starts_its_mock_drives_it_and_reports_every_key(tiny_bundle, tmp_path):
    report = tmp_path / "report.json"
    result = lm_run("--mock", "--model", tiny_bundle, "--steps", 12, "--report", report,
                    "--set", f"zenoh.robot=test/{tmp_path.name}")
    assert result.returncode == 0, result.stderr
    data = json.loads(report.read_text())
    assert REPORT_KEYS <= set(data)
    assert set(data["latency_ms"]) >= STAGES
    assert all(set(row) == {"p50", "p95", "p99", "max"} for row in data["latency_ms"].values())
    assert data["steps"] == 12 and data["provider"] == "CPUExecutionProvider"
    assert 3.0 < data["loop_hz"] < 6.0
    assert "p99" in result.stdout and "deadline misses" in result.stdout  # the printed table
    assert data["max_rss_mb"] > 50 and "peak memory" in result.stdout  # the runtime process's own peak


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "stopped"])
def test_a_dead_or_frozen_runtime_leaves_the_mock_stopped_within_the_ttl(mock_robot, observer, tiny_bundle, sig):
    process = start_lm_run("--mock", "--connect", mock_robot.endpoint, "--connect", observer.endpoint,
                           "--model", tiny_bundle, "--steps", 500, "--set", f"zenoh.robot={mock_robot.robot}")
    try:
        assert wait_until(lambda: observer.state()["moving"], 30), "the mock never moved"
        process.send_signal(sig)
        killed = time.time()
        if sig == signal.SIGKILL:
            process.wait(5)
        assert wait_until(lambda: not observer.state()["moving"], 2.0)
        stopped = time.time()
        assert process.poll() is None or sig == signal.SIGKILL  # a frozen one is still there, just silent
    finally:
        process.kill()
        process.wait(5)
    # The last command's TTL (0.6 s) plus one mock tick and the pose message's trip.
    assert stopped - killed <= 0.6 + 1 / 15 + 0.1


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_the_robot_then_shuts_down_cleanly(mock_robot, observer, tiny_bundle, sig):
    process = start_lm_run("--mock", "--connect", mock_robot.endpoint, "--connect", observer.endpoint,
                           "--model", tiny_bundle, "--steps", 500, "--set", f"zenoh.robot={mock_robot.robot}")
    try:
        assert wait_until(lambda: observer.state()["moving"], 30), "the mock never moved"
        process.send_signal(sig)
        sent = time.time()
        out, err = process.communicate(timeout=10)
        exited = time.time()
    finally:
        process.kill()
    assert process.returncode == 130, err
    assert exited - sent < 3.0
    last = observer.drain()[-1].message
    assert (last.x, last.y, last.yaw) == (0.0, 0.0, 0.0)
    assert "signal" in out and "Traceback" not in err


def assert_refused(result, fragment):
    assert result.returncode == 2, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("lm-run: error:")]
    assert len(errors) == 1 and fragment in errors[0], result.stderr
    assert "Traceback" not in result.stderr
    assert "started lm-mock-robot" not in result.stderr  # refused before anything could move


@pytest.mark.slow
def test_lm_run_mock_with_no_flags_drives_the_shipped_bundle_to_the_chair_and_says_so(tmp_path):
    """The README's first command: MAP 5, the chair behind the robot, the shipped bundle, no torch.

    The robot turns round, drives to the blue chair and stops in front of it. From this start the
    shipped bundle ends within the relaxed tolerance in 12 runs of 18 (the loop's timing varies from
    run to run); otherwise its stop is early, 21-31 cm and 10-12 deg round the round seat (README,
    docs/results/2026-12-24-random-worlds.md). So this asserts where every run ends,
    in front of that chair, and that the line says which of the two it was."""
    report, plot = tmp_path / "report.json", tmp_path / "path.png"
    result = lm_run("--mock", "--episodes", 2, "--report", report, "--plot", plot,
                    "--set", f"zenoh.robot=test/{tmp_path.name}", timeout=240, env={**os.environ, "HOME": str(tmp_path)})
    assert result.returncode == 0, result.stderr[-3000:]
    lines = [line for line in result.stdout.splitlines() if line.startswith("episode ")]
    assert len(lines) == 2, result.stdout
    ended = re.match(r"episode 1 in MAP 5 from R 1 m, A \+25 deg, O -135 deg: (reached the blue chair|stopped, but not "
                     r"at the goal pose): ([\d.]+) m and ([\d.]+) deg from the goal pose; .* relaxed \(30 cm, 10 deg\) "
                     r"(yes|no);", lines[0])
    assert ended, lines[0]
    assert float(ended[2]) <= 0.4 and float(ended[3]) <= 16.0, lines[0]  # in front of the chair, facing it
    assert (ended[1] == "reached the blue chair") == (ended[4] == "yes"), lines[0]
    assert lines[1].startswith("episode 2 in MAP 5 from R ")  # the next hard start, from the simulator's reset
    data = json.loads(report.read_text())
    assert data["model"].endswith("object-centric") and data["first_motion_s"] > 0
    assert plot.stat().st_size > 10_000 and "first motion" in result.stderr
    assert not (tmp_path / ".cache" / "lastmeter").exists()  # nothing exported: the bundle is shipped


@pytest.mark.slow
def test_in_a_room_with_two_chairs_the_shipped_bundle_drives_to_the_one_the_goal_views_show(tmp_path):
    """The red twin of MAP 5's blue chair stands 2.6 m away, in the front view from this start."""
    report = tmp_path / "report.json"
    result = lm_run("--mock", "--world", "two-chairs", "--start", "0.5,25,45", "--report", report,
                    "--set", f"zenoh.robot=test/{tmp_path.name}", timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    line = next(line for line in result.stdout.splitlines() if line.startswith("episode 1"))
    assert "reached the blue chair" in line and "relaxed (30 cm, 10 deg) yes" in line, line


def test_a_missing_bundle_is_refused(tmp_path):
    assert_refused(lm_run("--mock", "--model", tmp_path / "nope"), "does not exist")


def test_a_tampered_graph_is_refused(tiny_bundle, tmp_path):
    import shutil

    copy = tmp_path / "b"
    shutil.copytree(tiny_bundle, copy)
    with open(copy / "head.onnx", "ab") as handle:
        handle.write(b"tampered")
    assert_refused(lm_run("--mock", "--model", copy), "sha256")


def test_a_bundle_copied_without_its_weights_file_is_refused(tiny_bundle, tmp_path):
    import shutil

    copy = tmp_path / "b"
    shutil.copytree(tiny_bundle, copy)
    (copy / "weights.bin").unlink()
    assert_refused(lm_run("--mock", "--model", copy), "lacks weights.bin")


def test_a_manifest_from_another_format_version_is_refused(tiny_bundle, tmp_path):
    import shutil

    copy = tmp_path / "b"
    shutil.copytree(tiny_bundle, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["format"] = "lastmeter.bundle/7"
    (copy / "manifest.json").write_text(json.dumps(manifest))
    assert_refused(lm_run("--mock", "--model", copy), "lastmeter.bundle/7")


def test_a_malformed_config_value_is_refused(tiny_bundle):
    assert_refused(lm_run("--mock", "--model", tiny_bundle, "--set", "action.ttl_s=forever"), "action.ttl_s must be a number")


def test_lm_run_mock_runs_a_grounded_sam2_bundle_and_stops_when_the_target_is_lost(tiny_gsam2_bundle, tmp_path):
    # Random detector weights and a box threshold nothing passes: the target is never found.
    from runtime.recording import iter_messages

    report, recording = tmp_path / "report.json", tmp_path / "run.mcap"
    result = lm_run("--mock", "--model", tiny_gsam2_bundle, "--prompt", "green chair", "--steps", 20,
                    "--report", report, "--record", recording, "--set", f"zenoh.robot=test/{tmp_path.name}",
                    "--set", "grounding.box_threshold=1.0", "--set", "safety.max_lost_steps=3", timeout=180)
    assert "Traceback" not in result.stderr, result.stderr
    data = json.loads(report.read_text())
    assert data["steps"] == 3 and "target_lost" in json.dumps(data["safety_stops"]), data
    grounding = [json.loads(d) for topic, d, _ in iter_messages(recording) if topic == "/grounding"]
    assert len(grounding) == 3 and not any(g["found"] for g in grounding)  # what it (did not) see, every step


def test_a_bundle_too_slow_for_the_rate_is_refused_before_the_first_command(tiny_bundle, tmp_path):
    # a 0.05 ms budget no bundle meets: the start-up check times real steps on the mock's frames
    result = lm_run("--mock", "--model", tiny_bundle, "--set", "loop.budget_ms=0.05",
                    "--set", f"zenoh.robot=test/{tmp_path.name}")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("lm-run: error:")]
    assert len(errors) == 1 and "of the 0.05 ms budget" in errors[0] and "it can hold" in errors[0], result.stderr
    assert "a step takes" in result.stderr  # what the check measured, before refusing
    assert "--mock: " not in result.stderr  # a budget of its own is not the mock's to lower the rate for


def test_lm_run_mock_runs_at_the_rate_this_machine_holds_instead_of_refusing(tiny_bundle, tmp_path):
    # headrooms no step leaves at 5 Hz; displacement mode, so any lower rate can run it
    tight = ("--set", "loop.startup_headroom=0.001", "--set", "mock.adapt_headroom=0.001",
             "--set", "action.mode=displacement", "--set", f"zenoh.robot=test/{tmp_path.name}")
    report = tmp_path / "report.json"
    result = lm_run("--mock", "--model", tiny_bundle, "--steps", 1, "--report", report, *tight)
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
    data = json.loads(report.read_text())
    assert data["startup_check"]["rate_hz"] == 5.0 and 0 < data["rate_hz"] < 5.0
    assert "--mock: 5 Hz is too fast for this machine" in result.stderr and f"running at {data['rate_hz']:g} Hz" in result.stderr
    rate_lines = [line for line in result.stderr.splitlines() if "a step takes" in line]
    assert len(rate_lines) == 1 and "running at 5 Hz" not in result.stderr  # one line, the rate it runs at
    refused = lm_run("--mock", "--model", tiny_bundle, "--steps", 1, "--rate", 5, *tight)
    assert refused.returncode == 2 and "it can hold" in refused.stderr  # a rate the user chose is not changed


def test_lm_run_mock_grounds_on_the_simulators_masks_with_oracle_grounding(tiny_gsam2_bundle, tmp_path):
    # The mock publishes each view's target mask; the detector (which finds nothing) is bypassed.
    from runtime.recording import iter_messages

    report, recording = tmp_path / "report.json", tmp_path / "run.mcap"
    result = lm_run("--mock", "--model", tiny_gsam2_bundle, "--prompt", "green chair", "--steps", 6,
                    "--report", report, "--record", recording, "--set", f"zenoh.robot=test/{tmp_path.name}",
                    "--set", "grounding.source=oracle", "--set", "grounding.box_threshold=1.0",
                    "--world", "map1", "--set", "mock.start_pose=[0.0,0.3,0.0]", timeout=180)  # the chair ahead
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
    data = json.loads(report.read_text())
    assert data["steps"] == 6 and "target_lost" not in json.dumps(data["safety_stops"]), data
    assert data["startup_check"]["steps"] == 3 and data["holdable_hz"] > 0
    grounding = [json.loads(d) for topic, d, _ in iter_messages(recording) if topic == "/grounding"]
    assert len(grounding) == 6 and all(g["found"] for g in grounding)  # seen in every step
