"""``lm-bench``: the four ways of stepping a policy, timed and compared on the same frames."""

import json
import re

import numpy as np
import pytest

from bench.lm_bench import Row, agreement, authors_views, format_floor, main, time_interleaved, time_steady


@pytest.mark.slow  # exports and quantizes a bundle, then times six ways
def test_lm_bench_times_and_compares_the_four_ways(capsys, resnet_checkpoint, images_dir, tmp_path):
    out_json = tmp_path / "bench.json"
    code = main([str(resnet_checkpoint), "--sizes", "64", "--frames", str(images_dir), "--samples", "8",
                 "--steps", "20", "--fallback-margin", "0.5", "--steady", "20", "--steady-rate", "0",
                 "--json", str(out_json), "-q"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    result = json.loads(out_json.read_text())
    rows = {row["key"]: row for row in result["rows"]}
    assert {"a", "b", "c", "d", "c2", "d2", "d3"} <= set(rows)  # the step graph, encoder + head (2), no fallback (3)
    assert "step + goal graphs" in rows["d"]["name"] and rows["d2"]["name"].endswith("encoder + head")
    assert rows["d3"]["name"].endswith("no fp32 fallback") and rows["d3"]["fallback_rate"] is None
    assert 0 <= rows["d"]["fallback_rate"] <= 1 and "fp32 fallback on" in rows["d"]["note"]
    assert "(margin 0.5)" in rows["d"]["note"]  # the bundle was exported with the asked margin
    if rows["d"]["fallback_rate"] == 0:  # no near tie among the samples: int8 alone is the same bundle
        assert rows["d3"]["agreement_with_b"] == rows["d"]["agreement_with_b"]
    assert rows["a"]["speedup_vs_a"] == 1.0
    for key in "abcd":
        assert 0 < rows[key]["median_ms"] <= rows[key]["p99_ms"]
    for key in ("c", "d", "c2", "d2", "d3"):
        assert set(rows[key]["agreement_with_b"]) == {"x", "y", "yaw", "all_three"}
        assert rows[key]["provider"] == "CPUExecutionProvider"
    assert rows["d"]["agreement_with_b"]["all_three"] >= 0.75 and rows["c"]["agreement_with_b"]["all_three"] == 1.0
    assert rows["d2"]["agreement_with_b"] == rows["d"]["agreement_with_b"]  # the same int8 encoder either way
    checks = result["int8"]["64"]["int8_checks"]  # judged by lm-export's gates, which the bench only records
    assert checks["passed"] == (checks["failure"] == "")
    if not checks["passed"]:
        assert rows["d"]["note"].startswith(f"lm-export would refuse it: {checks['failure']}")
    assert re.search(r"^   64 \(d\) .*\d+\.\d% +\d+/", captured.out, re.MULTILINE), "the share of steps in fp32 is a column"
    assert result["stepped_samples"] == 4 and result["steps"] == 20 and result["rounds"] == 4
    # (c), (d) and (d3) also stepped alone; the layouts' comparison and torch's rows only interleaved
    assert result["steady_steps"] == 20 and result["steady_rate_hz"] == 0
    assert set(result["machine"]["int8_features"]) <= {"avx2", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8"}
    for key in ("c", "d", "d3"):
        assert 0 < rows[key]["steady_median_ms"] <= rows[key]["steady_p99_ms"]
        assert re.search(rf"^   64 \({key}\) +\d+\.\d +\d+\.\d +\d+\.\d\dx", captured.out, re.M)
    assert 0 <= rows["d"]["steady_fallback_rate"] <= 1 and rows["d3"]["steady_fallback_rate"] is None
    assert all(rows[key]["steady_median_ms"] is None for key in ("a", "b", "c2", "d2"))
    assert "20 consecutive steps back to back" in captured.out
    floor = result["int8"]["64"]["floor"]  # this CPU's int8 floor for the calibrated encoder
    assert floor["int8_macs"] > 0 and floor["floor_ms"] == pytest.approx(floor["int8_macs"] / floor["int8_macs_per_s"] * 1e3)
    assert re.search(r"^64x64: this CPU's int8 floor for the encoder is \d+\.\d ms .*\(d3\) steps at", captured.out, re.M)
    assert re.search(r"^   64 \(d\) +bundle int8", captured.out, re.M) and "vs (a)" in captured.out


def test_too_few_steps_for_a_p99_are_refused(capsys):
    code = main(["--steps", "5"])
    err = capsys.readouterr().err
    assert code == 2 and "at least 20 timed steps" in err and "Traceback" not in err


def test_a_steady_loop_keeps_its_pace_and_an_overrun_step_does_not_make_a_burst():
    now, sleeps, calls = [0.0], [], []
    took = {0: 0.02, 1: 0.15, 2: 0.02}  # seconds per sample: sample 1 overruns the 0.1 s period

    def step(index):
        calls.append(index)
        now[0] += took[index]

    def sleep(seconds):
        sleeps.append(round(seconds, 9))
        now[0] += seconds

    times = time_steady(step, count=3, warmup=1, timed=5, rate_hz=10, clock=lambda: now[0], sleep=sleep)
    assert calls == [0, 0, 1, 2, 0, 1]  # one untimed call, then the samples in turn
    assert times.round(6).tolist() == [20.0, 150.0, 20.0, 20.0, 150.0]
    # the period after the overrun is counted from its end: no step is squeezed in to catch up
    assert sleeps == [0.08, 0.08, 0.08]
    assert time_steady(step, count=3, warmup=0, timed=3, rate_hz=0, clock=lambda: now[0], sleep=sleep).size == 3
    assert len(sleeps) == 3  # back to back: never sleeps


def test_the_floor_line_says_how_far_int8_is_from_it_and_what_it_would_give_over_the_authors_way():
    rows = [Row(224, "a", "torch", "torch CPU", median_ms=200.0), Row(224, "d", "int8", "CPU", median_ms=30.0),
            Row(224, "d3", "int8 alone", "CPU", median_ms=25.0), Row(448, "d3", "int8 alone", "CPU", median_ms=99.0)]
    line = format_floor(rows, 224, {"int8_macs": 7.25e9, "int8_macs_per_s": 362.5e9, "floor_ms": 20.0})
    assert line.startswith("224x224: this CPU's int8 floor for the encoder is 20.0 ms (7.25 G int8 multiply-accumulates "
                           "a step at 362 G/s")
    assert "(d3) steps at 1.25x it" in line and "a step would be 10.0x (a)" in line
    alone = format_floor(rows, 448, {"int8_macs": 1e9, "int8_macs_per_s": 1e11, "floor_ms": 10.0})  # no (a) at 448
    assert "(d3) steps at 9.90x it" in alone and "(a)" not in alone


def test_too_short_a_steady_loop_is_refused(capsys):
    code = main(["--steady", "5"])
    err = capsys.readouterr().err
    assert code == 2 and "--steady 5: 0 (no paced loops) or at least 20 steps" in err and "Traceback" not in err
    code = main(["--steady-rate", "-1"])
    err = capsys.readouterr().err
    assert code == 2 and "--steady-rate -1: 0 (back to back) or a rate up to 100 Hz" in err


def test_a_negative_fine_tuning_is_refused_before_any_work(capsys):
    code = main(["--finetune-epochs", "-1"])
    err = capsys.readouterr().err
    assert code == 2 and "--finetune-epochs -1: 0 (weights as rounded) or more" in err and "Traceback" not in err


def test_a_negative_fallback_margin_is_refused_before_any_work(capsys):
    code = main(["--fallback-margin", "-0.1"])
    err = capsys.readouterr().err
    assert code == 2 and "--fallback-margin -0.1: 0 (int8 alone) or a positive logit margin" in err
    assert "Traceback" not in err


def test_the_ways_are_timed_in_alternating_rounds_so_a_slowdown_hits_them_alike(capsys):
    calls = []

    def way(name):
        return lambda index: calls.append((name, index))

    times = time_interleaved({"a": way("a"), "b": way("b")}, count=3, warmup=2, timed=6, rounds=3)
    assert {key: len(t) for key, t in times.items()} == {"a": 6, "b": 6}
    warm, rounds = calls[:4], calls[4:]
    assert warm == [("a", 0), ("a", 1), ("b", 0), ("b", 1)]
    # per round: one untimed call, then two timed ones, way after way; samples cycle on
    assert [name for name, _ in rounds] == ["a"] * 3 + ["b"] * 3 + ["a"] * 3 + ["b"] * 3 + ["a"] * 3 + ["b"] * 3
    assert [index for name, index in rounds if name == "a"] == [0, 0, 1, 2, 2, 0, 1, 1, 2]
    code = main(["--steps", "20", "--rounds", "21"])
    err = capsys.readouterr().err
    assert code == 2 and "--rounds 21: between 1 and --steps (20)" in err and "Traceback" not in err


def test_the_authors_preprocessing_resizes_to_640x480_then_crops_the_centre():
    import numpy as np

    image = np.zeros((240, 320, 3), np.uint8)
    image[:, 150:170] = 255  # a bright column at the centre survives the crop
    views = authors_views({"front": image}, ("front",), 224)
    assert tuple(views.shape) == (1, 1, 3, 224, 224)
    assert float(views.max()) <= 1.0 and float(views[0, 0, :, :, 112].mean()) > 0.9
    assert float(views[0, 0, :, :, 0].mean()) < 0.05


def test_agreement_counts_heads_and_whole_actions():
    got = agreement([(1, 1, 1), (0, 1, 2)], [(1, 1, 1), (0, 2, 2)])
    assert got == {"x": 1.0, "y": 0.5, "yaw": 1.0, "all_three": 0.5}


def test_more_frame_sets_than_test_starts_lie_on_the_way_to_the_goal():
    import math

    from sim.world import load_world
    from bench.lm_bench import approach_poses

    world = load_world("map2")
    goal = world.goal_pose(world.target_pose or (1.0, 0.0, 0.0))
    starts = world.starts(goal, "test")
    assert len(approach_poses(starts, goal, 7)) == 7
    poses = approach_poses(starts, goal, len(starts) + 50)
    assert len(poses) == len(starts) + 50 and poses[:len(starts)] == [s.pose for s in starts]
    for k, (x, y, _) in enumerate(poses[len(starts):]):
        sx, sy, _ = starts[k % len(starts)].pose
        # on the segment from its start to the goal: the two parts add up to the whole
        whole = math.dist((sx, sy), goal[:2])
        assert math.isclose(math.dist((sx, sy), (x, y)) + math.dist((x, y), goal[:2]), whole, abs_tol=1e-9)
        assert 0 < math.dist((x, y), goal[:2]) < whole


def test_rendered_int8_calibrates_on_a_training_world_and_steps_the_asked_one():
    from bench.lm_bench import bench_frames

    views = ("front", "left", "right", "back")
    calibration, stepped, source = bench_frames(None, "map2", "map1", 5, views)
    assert (len(calibration), len(stepped)) == (3, 2)
    # MAP 2 is MAP 1's room at the test grid's starts: MAP 1's frames come from its training grid
    assert source == "3 renders of MAP 1 (train starts) to calibrate, 2 renders of MAP 2 (test starts) to step"
    assert not any(np.array_equal(c[0][view], s[0][view]) for c in calibration for s in stepped for view in views)


def test_an_evaluation_world_is_refused_for_calibration_before_any_work(capsys):
    code = main(["--calibration-world", "map3"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "--calibration-world map3 is an evaluation world, held out from calibration statistics" in err


@pytest.mark.slow  # an int8 export and renders of two worlds for an offline benchmark: 4 s of the fast tier
def test_the_fallback_margin_sweep_calibrates_on_map1_and_steps_map2(capsys, resnet_checkpoint):
    from bench.fallback_margin import main as sweep

    sweep([str(resnet_checkpoint), "--samples", "4", "--calibrate-every", "2", "--margins", "0.1,0.3"])
    out = capsys.readouterr().out
    assert "2 stepped samples of 2 renders of MAP 2 (test starts)" in out
    assert "calibrated on 2 of 2 renders of MAP 1 (train starts)" in out
    assert re.search(r"^fallback_margin 0\.1: all-three agreement \d+\.\d%, fp32 steps \d+\.\d%$", out, re.M)


def test_an_unknown_weight_rounding_is_refused_before_any_work(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--weight-rounding", "stochastic"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "--weight-rounding: invalid choice: 'stochastic'" in err and "Traceback" not in err
