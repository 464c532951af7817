"""lm-eval's report and plots, its refusals, and lm-collect recording a demonstration in-process."""

import json

import pytest

from runtime.recording import read_episode
from sim.collect import main as collect_main
from sim.eval_cli import main as eval_main
from sim.evaluate import EpisodeRecord, evaluation_report
from sim.metrics import score_episode
from sim.plots import plot_report
from sim.world import Start


def record(final, goal=(0.0, 0.0, 0.0)):
    start = Start(0.5, 0.0, 45.0, (0.5, 0.0, 0.8))
    path = [start.pose, final]
    return EpisodeRecord(start, "reached", "goal_reached: 2 consecutive stop decisions", 12, 2.4, path, final,
                         score_episode(path, goal), com_px={"front_com_px": [320.0, 240.0],
                                                            "goal_front_com_px": [330.0, 250.0]})


def test_the_report_summarises_and_the_plots_are_written(tmp_path):
    report = evaluation_report("MAP 2", "bundles/x", [record((0.05, 0.0, 0.01)), record((0.6, 0.0, 0.0))],
                               (0.0, 0.0, 0.0), {"target_pose": [1.2, 0.0, 3.14]})
    assert report["summary"]["relaxed_pct"] == 50.0 and report["mean_steps"] == 12
    json.dumps(report)  # what lm-eval writes
    paths = plot_report(report, tmp_path)
    assert [p.name for p in paths] == ["trajectories.png", "com.png"] and all(p.stat().st_size > 1000 for p in paths)


def test_the_loop_summary_counts_misses_over_the_run_and_what_the_robot_recorded():
    import dataclasses

    from sim.evaluate import format_loop_summary, loop_summary

    kept = dataclasses.replace(record((0.05, 0.0, 0.01)), deadline_misses=1, frame_age_ms=[40.0] * 99 + [400.0],
                               command_ms=[10.0] * 12,
                               checks={"stopped": True, "lease_returned": False, "velocity_after_stop": 2})
    clean = dataclasses.replace(record((0.05, 0.0, 0.01)), frame_age_ms=[50.0] * 100, command_ms=[12.0] * 12,
                                checks={"stopped": True, "lease_returned": True, "velocity_after_stop": 0})
    summary = loop_summary([kept, clean])
    assert summary["steps"] == 24 and summary["deadline_misses"] == 1
    assert summary["frame_age_ms"]["max"] == 400.0 and 50.0 <= summary["frame_age_ms"]["p99"] < 400.0
    assert summary["robot"] == {"episodes": 2, "ended_stopped": 2, "lease_returned": 1, "velocity_after_stop": 2}
    line = format_loop_summary(summary)
    assert "24 steps, 1 deadline misses" in line and "lease returned after 1/2" in line and "2 velocity commands" in line
    assert "the robot" not in format_loop_summary(loop_summary([record((0.05, 0.0, 0.01))]))  # the mock keeps no record
    json.dumps(summary)


@pytest.mark.parametrize("argv, message", [
    (["--world", "nowhere", "--expert"], "neither one of map1"),
    (["--world", "map2", "--expert", "--set", "expert.deadband_m=0"], "expert.deadband_m must be in (0, 1] m, not 0.0"),
    (["--world", "map2", "--model", "no/such/bundle"], "does not exist"),
    (["--world", "map2", "--expert", "--workers", "0"], "argument --workers: 0 is outside [1, 64]"),
    (["--world", "map2", "--expert", "--episodes", "-1"], "argument --episodes: -1 is outside [1, 100,000]"),
    (["--world", "map2", "--expert", "--episodes", "0"], "argument --episodes: 0 is outside [1, 100,000]"),
    (["--world", "map2", "--expert", "--out", __file__], "is a file: name a directory"),
    (["--world", "map2", "--expert", "--mask-noise"], "perturbs the oracle masks"),
    (["--world", "random:x", "--expert"], "a randomised world is random:<seed>"),
    (["--world", "random:4000000+0", "--expert"], "a sweep is random:<first seed>+<count of worlds>"),
    (["--world", "random:4000000+5", "--expert", "--episodes", "4"], "at most one world per start (4 here)"),
    (["--world", "random:4000000+5", "--expert", "--robot", "spot", "--episodes", "4"], "at most one world per start"),
])
def test_lm_eval_refuses_bad_input_before_starting_a_mock(capsys, argv, message):
    assert exit_code(eval_main, argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if line.startswith("lm-eval: error:")]) == 1


def exit_code(main, argv) -> int:
    """A tool's exit code, whether it returns it or argparse exits with it (a flag out of range)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize("argv, message", [
    (["--world", "random", "--seed", "-1"], "argument --seed: -1 is outside [0, 4,294,967,295]"),
    (["--world", "map1", "--episodes", "0"], "argument --episodes: 0 is outside [1, 1,000,000]"),
    (["--world", "random:4000000"], "lm-collect draws its randomised worlds itself"),
    (["--world", "random", "--seed", "3999999", "--episodes", "2"], "held out for lm-eval's sweeps"),
    (["--world", "random", "--seed", "4999999", "--episodes", "1"], "held out for lm-eval's sweeps"),
    (["--world", "random", "--seed", "3999999", "--episodes", "4", "--per-world", "2"], "with 2 worlds reaches seeds"),
    (["--world", "map1", "--per-world", "2"], "--per-world deals episodes out among randomised worlds"),
    (["--world", "random", "--episodes", "2", "--per-world", "0"], "argument --per-world: 0 is outside [1, 10,000]"),
    (["--world", "map1", "--max-steps", "0"], "argument --max-steps: 0 is outside [1, 100,000]"),
    (["--world", "map1", "--out", __file__], "is a file: name a directory"),
    (["--world", "map1", "--rgb"], "--rgb chooses Spot's body cameras' kind: use it with --rig spot"),
    (["--world", "map1", "--rig", "spot", "--image-size", "0x320"], "each side must be 16 to 4096 px"),
])
def test_lm_collect_refuses_bad_counts_and_outputs_before_any_episode(capsys, argv, message):
    from sim.collect import main as collect_main

    assert exit_code(collect_main, argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_lm_collect_records_an_expert_demonstration(tmp_path, capsys):
    out = tmp_path / "demos"
    assert collect_main(["--world", "map1", "--episodes", "1", "--image-size", "32x32", "--out", str(out)]) == 0
    index = json.loads((out / "index.json").read_text())
    assert index["episodes"][0]["reached"] and index["image_size"] == [32, 32]
    episode = read_episode(out / index["episodes"][0]["file"])
    assert len(episode.steps) == index["steps"] and episode.classes[-1] == (1, 1, 1) and len(episode.goal) == 4
    assert "recorded 1 episodes" in capsys.readouterr().out


def test_lm_collect_records_each_episode_in_a_randomised_world_of_its_own(tmp_path):
    out = tmp_path / "random"
    assert collect_main(["--world", "random", "--episodes", "2", "--seed", "5", "--image-size", "32x32",
                         "--out", str(out)]) == 0
    index = json.loads((out / "index.json").read_text())
    assert [e["file"].split("_")[-1] for e in index["episodes"]] == ["seed5.mcap", "seed6.mcap"]
    goals = [read_episode(out / e["file"]).goal for e in index["episodes"]]
    assert not all((goals[0][v] == goals[1][v]).all() for v in goals[0])  # each its own goal views


def test_per_world_records_several_episodes_in_each_randomised_world_from_starts_of_their_own(tmp_path):
    import argparse

    from sim.collect import random_world_tasks

    def tasks(per_world: int, episodes: int) -> list:
        args = argparse.Namespace(episodes=episodes, per_world=per_world, seed=7, max_steps=5, target_masks=False)
        return random_world_tasks(args, None, (32, 32), tmp_path)

    dealt = tasks(2, 5)
    assert [t[0] for t in dealt] == ["random:7", "random:7", "random:8", "random:8", "random:9"]
    assert len({t[1].pose for t in dealt}) == 5 and len({t[4] for t in dealt}) == 5  # own starts, own files
    assert dealt[0][2] == dealt[1][2] != dealt[2][2]  # one goal a world
    one_each = tasks(1, 3)  # a world's first start does not depend on --per-world
    assert [t[1].pose for t in one_each] == [dealt[0][1].pose, dealt[2][1].pose, dealt[4][1].pose]


def test_lm_collect_records_spots_four_views_from_its_five_greyscale_body_cameras(tmp_path):
    out = tmp_path / "spot"
    assert collect_main(["--world", "map1", "--episodes", "1", "--rig", "spot", "--image-size", "60x80",
                         "--max-steps", "3", "--out", str(out)]) == 0
    index = json.loads((out / "index.json").read_text())
    assert (index["rig"], index["spot_cameras"]) == ("spot", "greyscale 60x80")
    episode = read_episode(out / index["episodes"][0]["file"])
    assert {v: image.ndim for v, image in episode.goal.items()} == {"front": 2, "left": 2, "right": 2, "back": 2}
    assert episode.goal["left"].shape == (60, 80) and episode.goal["front"].shape[1] > 80  # the stitched front


@pytest.mark.parametrize("argv, message", [
    (["--world", "map3", "--episodes", "1"], "held out from collection"),
    (["--world", "random"], "needs --episodes"),
])
def test_lm_collect_refuses_evaluation_worlds_and_an_unbounded_random_run(tmp_path, capsys, argv, message):
    assert collect_main([*argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def _share(job):
    kind, marker = job
    if kind == "fail":
        from configs.errors import UserError

        raise UserError("this share's robot refused the bundle")
    import time
    from pathlib import Path

    time.sleep(6)
    Path(marker).write_text("finished")
    return kind


def test_a_failing_share_ends_the_evaluation_at_once_not_after_the_other_shares(tmp_path):
    from configs.errors import UserError
    from sim.eval_cli import local_map

    marker = tmp_path / "the-slow-share-finished"
    with pytest.raises(UserError, match="refused the bundle"):
        local_map(_share, [("slow", str(marker)), ("fail", str(marker))], 2)
    assert not marker.exists()  # its robot was stopped, not waited for


def _wait(seconds: float) -> float:
    import time

    time.sleep(seconds)
    return seconds


def test_shares_come_back_in_the_jobs_order_whichever_ends_first():
    from sim.eval_cli import local_map

    assert local_map(_wait, [0.5, 0.0, 0.2], 3) == [0.5, 0.0, 0.2]



def test_any_per_world_text_is_refused_in_one_line_or_taken_as_its_count(capsys):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from sim.collect import main as collect_main

    @settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(st.one_of(st.integers(-10**6, 10**6).map(str), st.text(max_size=12)))
    def check(text):
        # map3 is an evaluation world: whatever --per-world parses to, nothing is ever collected
        code = exit_code(collect_main, ["--world", "map3", "--episodes", "1", f"--per-world={text}"])
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if "error:" in line]
        assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
        try:
            value = int(text)
        except ValueError:
            value = None
        parsed = value is not None and 1 <= value <= 10_000
        assert ("--per-world" in lines[0]) == (not parsed or value > 1), err

    check()
