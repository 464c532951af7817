"""Files that are not what they seem (binary, a FIFO, a directory, huge, an alias bomb, nested past
reading) are refused in one line before anything runs, whichever kind of input they stand for; an
error nobody foresaw is one line too, with ``--debug`` for its traceback."""

from __future__ import annotations

import os
import shutil

import pytest

from configs.errors import UserError, run_reporting_errors
from configs.loader import MAX_YAML_BYTES, read_yaml

ALIAS_BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{n}: &{n} [{', '.join(['*' + p] * 9)}]\n" for p, n in zip("abcdefgh", "bcdefghi"))


def bad_files(tmp_path) -> dict:
    """Each kind of file that is not a small UTF-8 YAML mapping, by name."""
    out = {}
    out["binary"] = tmp_path / "binary.yaml"
    out["binary"].write_bytes(b"\xff\xfe\x00 loop: {rate_hz: 5}")
    out["fifo"] = tmp_path / "fifo.yaml"
    os.mkfifo(out["fifo"])
    out["directory"] = tmp_path / "directory.yaml"
    out["directory"].mkdir()
    out["huge"] = tmp_path / "huge.yaml"
    out["huge"].write_text("# " + "x" * MAX_YAML_BYTES + "\n")
    out["alias-bomb"] = tmp_path / "bomb.yaml"
    out["alias-bomb"].write_text(ALIAS_BOMB)
    out["deep"] = tmp_path / "deep.yaml"
    out["deep"].write_text("a: " + "[" * 20000 + "]" * 20000 + "\n")
    out["not-a-mapping"] = tmp_path / "list.yaml"
    out["not-a-mapping"].write_text("- 1\n- 2\n")
    out["number-keys"] = tmp_path / "keys.yaml"
    out["number-keys"].write_text("1: 2\n")
    out["missing"] = tmp_path / "missing.yaml"
    return out


REASONS = {"binary": "is not UTF-8 text", "fifo": "is not a regular file", "directory": "is a directory",
           "huge": "more than the 1,048,576 it may be", "alias-bomb": "expands to more than 100,000 values",
           "deep": "is not valid YAML", "not-a-mapping": "must hold a mapping", "number-keys": "has a key that is not text",
           "missing": "does not exist"}


def one_line(capsys, code: int, tool: str) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith(f"{tool}: error: "), err
    assert "Traceback" not in err and len(err) <= 300
    return err


def test_each_kind_of_bad_yaml_file_is_refused_by_the_reader(tmp_path):
    for name, path in bad_files(tmp_path).items():
        with pytest.raises(UserError, match=REASONS[name]):
            read_yaml(path)


@pytest.mark.parametrize("tool, module, argv", [
    ("lm-run", "runtime.cli", ["--mock", "-q", "--config"]),
    ("lm-eval", "sim.eval_cli", ["--world", "map2", "--expert", "--config"]),
    ("lm-export", "export.cli", ["missing.pt", "--config"]),
    ("lm-train", "training.cli", ["--recipe", "object-centric", "--config"]),
    ("lm-mock-robot", "sim.mock_robot", ["--config"]),
], ids=lambda v: v if isinstance(v, str) and v.startswith("lm-") else None)
def test_a_settings_file_that_is_not_what_it_seems_is_one_line(tool, module, argv, tmp_path, capsys, no_driver):
    import importlib

    main = importlib.import_module(module).main
    for name, path in bad_files(tmp_path).items():
        assert REASONS[name] in one_line(capsys, main([*argv, str(path)]), tool), name


def test_a_world_file_that_is_not_what_it_seems_is_one_line(tmp_path, capsys, no_driver):
    from sim.eval_cli import main

    files = bad_files(tmp_path)
    for name in ("binary", "fifo", "alias-bomb", "not-a-mapping"):
        assert REASONS[name] in one_line(capsys, main(["--world", str(files[name]), "--expert"]), "lm-eval"), name
    (tmp_path / "world.yaml").write_text("scene: nowhere.xml\ntarget: {body: target}\n")
    assert "its scene nowhere.xml is not a file" in one_line(capsys, main(["--world", str(tmp_path / "world.yaml"), "--expert"]), "lm-eval")
    (tmp_path / "world.yaml").write_text("scene: x.xml\ntarget: {body: target}\ntarget_pose: [1, .inf, 0]\n")
    assert "target_pose[1] must be a finite number" in one_line(capsys, main(["--world", str(tmp_path / "world.yaml"), "--expert"]), "lm-eval")


def test_a_manifest_that_is_not_what_it_seems_is_one_line(tiny_bundle, tmp_path, capsys, no_driver):
    from runtime.cli import main

    bundle = tmp_path / "bundle"
    shutil.copytree(tiny_bundle, bundle)
    manifest = bundle / "manifest.json"
    manifest.write_bytes(b"\xff\xfe{}")
    assert "is not UTF-8 text" in one_line(capsys, main(["--mock", "--model", str(bundle), "-q"]), "lm-run")
    manifest.write_text("[" * 5000 + "]" * 5000)
    assert "is not valid JSON" in one_line(capsys, main(["--mock", "--model", str(bundle), "-q"]), "lm-run")
    manifest.unlink()
    os.mkfifo(manifest)
    assert "not a model bundle" in one_line(capsys, main(["--mock", "--model", str(bundle), "-q"]), "lm-run")


def test_an_error_nobody_foresaw_is_one_line_naming_what_was_being_done(capsys, monkeypatch):
    from configs.errors import DEBUG_ENV, doing

    def broken() -> int:
        with doing("reading the goal views"):
            raise RuntimeError("front\nsecond line")

    monkeypatch.delenv(DEBUG_ENV, raising=False)
    assert run_reporting_errors("lm-run", broken) == 2
    err = capsys.readouterr().err
    assert err.strip() == "lm-run: error: while reading the goal views: RuntimeError: front / second line (--debug shows the traceback)"
    with pytest.raises(RuntimeError):
        run_reporting_errors("lm-run", broken, debug=True)
    monkeypatch.setenv(DEBUG_ENV, "1")
    with pytest.raises(RuntimeError):
        run_reporting_errors("lm-run", broken)
