"""Every tool refuses bad input (a setting that is not a finite number, a missing path, a held-out world)
with exit 2 and one line, before it does any work or writes anything.

A nan passes every range check (``age > nan`` is never true) and an inf lifts every limit; they
come in through ``--set``, a config file, or a numeric flag (``--rate``, ``--lr`` take "nan").
"""

import importlib

import pytest

TOOLS = [
    ("lm-run", "runtime.cli", ["--mock", "-q", "--rate", "nan"], "loop.rate_hz must be a number, not 'nan'"),
    ("lm-run", "runtime.cli", ["--mock", "-q", "--budget-ms", "inf"], "loop.budget_ms must be a number, not 'inf'"),
    ("lm-export", "export.cli", ["missing.pt", "--set", "parity.max_abs_logit_diff=.nan"], "parity.max_abs_logit_diff must be a finite number"),
    ("lm-train", "training.cli", ["--recipe", "object-centric", "--lr", "nan"], "lr must be a number, not 'nan'"),
    ("lm-train", "training.cli", ["--recipe", "object-centric", "--set", "recipe.lr=.inf"], "recipe.lr must be a finite number"),
    ("lm-eval", "sim.eval_cli", ["--expert", "--set", "safety.max_frame_age_s=.nan"], "safety.max_frame_age_s must be a finite number"),
    ("lm-eval", "sim.eval_cli", ["--expert", "--set", "mask_noise.drop_view_p=.nan"], "mask_noise.drop_view_p must be a finite number"),
    ("lm-collect", "sim.collect", ["--world", "map1", "--set", "expert.deadband_m=.inf"], "expert.deadband_m must be a finite number"),
    ("lm-mock-robot", "sim.mock_robot", ["--set", "mock.rate_hz=.nan"], "mock.rate_hz must be a finite number"),
    ("lm-mock-robot", "sim.mock_robot", ["--start-pose", "nan,0,0"], "has a value that is not a finite number"),
    ("lm-train", "training.cli", ["/nonexistent/episodes"], "training data /nonexistent/episodes does not exist"),
    ("lm-collect", "sim.collect", ["--world", "map3", "--episodes", "1"], "held out from collection"),
    ("lm-eval", "sim.eval_cli", ["--world", "map9", "--expert"], "world 'map9' is neither one of"),
    ("lm-export", "export.cli", ["/nonexistent/ckpt.pt"], "checkpoint /nonexistent/ckpt.pt does not exist"),
    ("lm-train", "training.cli", ["--recipe", "segmenter", "--set", "segmenter.lr=.nan"], "segmenter.lr must be a finite number"),
    ("lm-train", "training.cli", ["--recipe", "segmenter", "episodes/"], "DATA fine-tunes an existing segmenter: add --init SEG.pt"),
    ("lm-run", "runtime.cli", ["--mock", "-q", "--set", "grounding.source=magic"], "grounding.source must be one of auto, detector, segmenter, oracle"),
    ("lm-run", "runtime.cli", ["--mock", "-q", "--set", "grounding.segmenter_threshold=1.5"], "grounding.segmenter_threshold must be in (0, 1)"),
]


@pytest.mark.parametrize("tool, module, argv, fragment", TOOLS, ids=[f"{t[0]}:{t[3].split()[0]}:{t[2][-1]}" for t in TOOLS])
def test_a_bad_input_is_one_line_and_exit_2_and_writes_nothing(capsys, tmp_path, monkeypatch, tool, module, argv, fragment):
    monkeypatch.chdir(tmp_path)  # every tool's default outputs are relative: none may appear
    code = importlib.import_module(module).main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith(f"{tool}: error:")]
    assert code == 2 and len(lines) == 1 and fragment in lines[0], err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
