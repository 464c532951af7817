"""``lm-run`` in-process: what it refuses before anything moves, and how it finds its model."""

import numpy as np
import pytest

from runtime.cli import main
from runtime.default_model import DEFAULT_NAME, cache_dir, random_resnet_bundle, resolve_model
from runtime.goal import load_goal_dir, save_goal_dir
from runtime.manifest import MANIFEST_NAME


def one_line_error(capsys, code, fragment):
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("lm-run: error:")]
    assert code == 2 and len(lines) == 1 and fragment in lines[0], err
    assert "Traceback" not in err


def test_a_missing_bundle_is_one_line(capsys, tmp_path):
    one_line_error(capsys, main(["--mock", "--model", str(tmp_path / "nope"), "-q"]), "does not exist")


def test_a_malformed_setting_is_refused_before_the_bundle_is_read(capsys, tmp_path):
    one_line_error(capsys, main(["--mock", "--model", str(tmp_path / "nope"), "--set", "loop.rate_hz=fast"]),
                   "loop.rate_hz must be a number")


def test_spot_needs_a_goal_and_a_recorded_goal_with_the_mock_needs_a_running_mock(capsys, tiny_bundle, tmp_path):
    one_line_error(capsys, main(["--robot", "spot", "--hostname", "h", "--model", str(tiny_bundle), "-q"]),
                   "needs --goal DIR")
    one_line_error(capsys, main(["--mock", "--record-goal", str(tmp_path / "g"), "-q"]), "pass --connect ENDPOINT")


def test_spot_refuses_to_drive_without_a_model_named_and_takes_a_builtin_one_when_named(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("LASTMETER_CACHE", str(tmp_path))
    one_line_error(capsys, main(["--robot", "spot", "--hostname", "h", "--goal", str(tmp_path), "-q"]),
                   "needs --model BUNDLE")
    assert not (tmp_path / DEFAULT_NAME).exists()  # refused before anything was even built
    # named explicitly, it goes on to load it
    import runtime.cli
    from configs.errors import UserError

    def load_policy(args, config, say):
        raise UserError(f"loading {args.model}")

    monkeypatch.setattr(runtime.cli, "load_policy", load_policy)
    one_line_error(capsys, main(["--robot", "spot", "--hostname", "h", "--goal", str(tmp_path), "--model",
                                 "builtin:object-centric", "-q"]), "loading builtin:object-centric")


@pytest.mark.parametrize("flags, fragment", [
    (["--robot", "spot", "--hostname", "h", "--world", "map2"], "use them with --mock"),
    (["--robot", "spot", "--hostname", "h", "--episodes", "3"], "use them with --mock"),
    (["--mock", "--connect", "tcp/127.0.0.1:7447", "--start", "1,0,90"], "drop --connect"),
    (["--mock", "--start", "1,0"], "--start '1,0' is not R,A,O"),
    (["--mock", "--start", "0,0,90"], "mock.start.radius_m must be"),
    (["--mock", "--start", "1,0,400"], "mock.start.heading_deg must be"),
    (["--mock", "--model", "builtin:resnet50"], "no built-in bundle 'builtin:resnet50'"),
])
def test_the_mocks_own_flags_are_checked_before_anything_starts(capsys, flags, fragment):
    one_line_error(capsys, main([*flags, "-q"]), fragment)


def test_the_episodes_flag_takes_a_count(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--mock", "--episodes", "0"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "argument --episodes: 0 is outside [1, 10,000]" in err and "Traceback" not in err


def test_a_goal_set_round_trips_through_its_directory_and_names_a_missing_view(tmp_path):
    rng = np.random.default_rng(0)
    images = {v: rng.integers(0, 256, (8, 12, 3), dtype=np.uint8) for v in ("front", "left")}
    save_goal_dir(images, tmp_path / "goal")
    loaded = load_goal_dir(tmp_path / "goal", ("front", "left"))
    assert all(np.array_equal(loaded[v], images[v]) for v in images)  # PNG: lossless, RGB kept
    with pytest.raises(Exception, match="no image for view 'back'"):
        load_goal_dir(tmp_path / "goal", ("front", "back"))
    with pytest.raises(Exception, match="record one with --record-goal"):
        load_goal_dir(tmp_path / "missing", ("front",))


def test_the_default_bundle_is_taken_from_the_cache_when_it_is_there(monkeypatch, tmp_path):
    monkeypatch.setenv("LASTMETER_CACHE", str(tmp_path))
    assert cache_dir() == tmp_path
    (tmp_path / DEFAULT_NAME).mkdir()
    (tmp_path / DEFAULT_NAME / MANIFEST_NAME).write_text("{}")
    said = []
    assert random_resnet_bundle(log=said.append) == tmp_path / DEFAULT_NAME and said == []  # nothing exported
    assert resolve_model("builtin:resnet18-random", log=said.append) == tmp_path / DEFAULT_NAME and said == []


def test_without_a_model_the_mock_drives_the_shipped_bundle():
    path = resolve_model(None)
    assert path == resolve_model("builtin:object-centric") and (path / MANIFEST_NAME).is_file()
