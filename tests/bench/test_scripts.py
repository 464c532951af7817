"""Every benchmark is a module of the ``bench`` package that answers ``--help`` (no sys.path edits)."""

import importlib
import pkgutil
import sys

import pytest

import bench

SCRIPTS = sorted(m.name for m in pkgutil.iter_modules(bench.__path__) if m.name != "lm_bench")


@pytest.mark.parametrize("name", SCRIPTS)
def test_each_benchmark_imports_as_a_module_and_prints_its_usage(name, monkeypatch, capsys):
    module = importlib.import_module(f"bench.{name}")
    monkeypatch.setattr(sys, "argv", [f"python -m bench.{name}", "--help"])
    with pytest.raises(SystemExit) as done:
        module.main()
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: python -m bench." + name) and "--help" in out


def test_lm_bench_answers_help(capsys):
    from bench.lm_bench import main

    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0 and "usage: lm-bench" in capsys.readouterr().out
