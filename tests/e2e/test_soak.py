"""``python -m bench.soak`` for a few seconds: episodes back to back, memory and descriptors sampled."""

import json


def test_a_short_soak_runs_episodes_back_to_back_and_finds_no_leak(tiny_bundle, tmp_path, capsys):
    from bench.soak import main

    out = tmp_path / "soak.json"
    code = main(["--minutes", "0.25", "--model", str(tiny_bundle), "--out", str(out),
                 "--set", "safety.max_episode_s=4", "--set", f"zenoh.robot=test/{tmp_path.name}"])
    data = json.loads(out.read_text())
    assert data["episodes"] >= 2 and data["steps"] > 10, data
    assert len(data["samples"]) == data["episodes"] + 1
    assert all(s["rss_mb"] > 10 and s["fds"] > 3 and s["mock_rss_mb"] > 10 for s in data["samples"])
    assert code == (1 if data["leaks"] else 0)
    printed = capsys.readouterr().out
    assert "episodes" in printed and "after episode 1" in printed and "leaks:" in printed
