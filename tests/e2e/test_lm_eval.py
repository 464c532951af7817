"""``lm-eval`` through the real chain with the expert: the harness itself must score 100%."""

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_a_short_lm_eval_with_the_expert_scores_every_episode(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sim.eval_cli", "--world", "map2", "--expert", "--episodes", "3", "--out", tmp_path],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    summary = report["summary"]
    assert summary["episodes"] == 3
    assert summary["relaxed_pct"] == 100.0 and summary["strict_pct"] == 100.0 and summary["com_pct"] == 100.0
    assert summary["SR"] == 100.0 and summary["SPL"] > 90 and summary["nDTW"] > 80
    assert all(e["outcome"] == "reached" for e in report["episodes"])
    assert (tmp_path / "trajectories.png").stat().st_size > 1000 and (tmp_path / "com.png").is_file()
    assert "T-30 cm, R-10 deg" in result.stdout  # the thesis-shaped table


def test_lm_eval_refuses_a_bundle_too_slow_for_its_rate_before_any_episode(tiny_bundle, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sim.eval_cli", "--world", "map2", "--model", tiny_bundle, "--episodes", "2",
         "--out", tmp_path, "--set", "loop.budget_ms=0.05"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("lm-eval: error:")]
    assert len(errors) == 1 and "of the 0.05 ms budget" in errors[0] and "it can hold" in errors[0], result.stderr
    assert "[1/2]" not in result.stderr and not (tmp_path / "report.json").exists()


def test_lm_eval_with_workers_splits_the_starts_and_reports_them_in_grid_order(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sim.eval_cli", "--world", "map2", "--expert", "--episodes", "4", "--workers", "2",
         "--out", tmp_path], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["workers"] == 2 and report["summary"]["episodes"] == 4
    assert "[worker 1/2]" in result.stderr and "[worker 2/2]" in result.stderr
    from sim.world import load_world, spread

    world = load_world("map2")
    expected = [s.label for s in spread(world.starts(tuple(report["goal_pose"])), 4)]
    labels = [f"R{e['start']['R']:g}_A{e['start']['A']:+g}_O{e['start']['O']:+g}" for e in report["episodes"]]
    assert labels == expected and report["summary"]["relaxed_pct"] == 100.0


def test_lm_eval_on_a_local_ray_instance_reports_what_the_process_pool_reports(tmp_path):
    import pytest

    pytest.importorskip("ray", reason="the [scale] extra")
    reports = {}
    for engine, extra in (("local", []), ("ray", ["--ray"])):
        result = subprocess.run(
            [sys.executable, "-m", "sim.eval_cli", "--world", "map2", "--expert", "--episodes", "4", "--workers", "2",
             "--out", tmp_path / engine, *extra], cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, result.stderr[-2000:]
        reports[engine] = json.loads((tmp_path / engine / "report.json").read_text())
    assert reports["ray"]["engine"] == "ray" and reports["local"]["engine"] == "local"
    starts = {engine: [e["start"] for e in report["episodes"]] for engine, report in reports.items()}
    assert starts["ray"] == starts["local"] and len(starts["ray"]) == 4
    assert reports["ray"]["summary"]["relaxed_pct"] == reports["local"]["summary"]["relaxed_pct"] == 100.0


def test_a_sweep_of_randomised_worlds_deals_the_starts_out_among_them_each_on_its_own_mock(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sim.eval_cli", "--world", "random:4000000+2", "--expert", "--episodes", "4",
         "--workers", "2", "--out", tmp_path], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["world"] == "random worlds 4000000..4000001" and report["summary"]["episodes"] == 4
    assert [row["world"] for row in report["worlds"]] == ["random world 4000000", "random world 4000001"]
    assert report["episode_worlds"] == ["random world 4000000", "random world 4000001"] * 2  # grid order, dealt out
    assert [row["episodes"] for row in report["worlds"]] == [2, 2] and report["worlds"][0]["goal_pose"] != \
        report["worlds"][1]["goal_pose"]
    assert report["summary"]["relaxed_pct"] == 100.0 and report["ended_at_other"] == 0
    assert "2 worlds, 2 with every episode reached" in result.stdout
    assert not (tmp_path / "trajectories.png").exists()  # one plot of several worlds' frames would mislead
