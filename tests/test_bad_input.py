"""Every tool refuses a setting that is not a finite number with exit 2 and one line, before it does any work.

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
]


@pytest.mark.parametrize("tool, module, argv, fragment", TOOLS, ids=[f"{t[0]}:{t[3].split()[0]}:{t[2][-1]}" for t in TOOLS])
def test_a_non_finite_setting_is_one_line_and_exit_2(capsys, tool, module, argv, fragment):
    code = importlib.import_module(module).main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith(f"{tool}: error:")]
    assert code == 2 and len(lines) == 1 and fragment in lines[0], err
    assert "Traceback" not in err
