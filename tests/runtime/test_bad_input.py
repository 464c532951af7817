"""Bad input to lm-run: exit 2, one line naming the input and the fix, no traceback, nothing moved.

Each case fails before a robot is reached (no driver is ever connected), so nothing can move.
"""

import pytest

from runtime.cli import main, prompt_credentials
from tests.conftest import edited_copy
from tests.runtime.test_cli import one_line_error


@pytest.fixture
def goal_dir(tmp_path):
    import numpy as np

    from runtime.goal import save_goal_dir

    return save_goal_dir({v: np.zeros((64, 64, 3), np.uint8) for v in ("front", "left", "right", "back")}, tmp_path / "goal")


@pytest.fixture
def broken_bundle(tiny_bundle, tmp_path):
    """A copy of the tiny bundle whose manifest a test edits."""
    return edited_copy(tiny_bundle, tmp_path / "bundle")


def spot(bundle, goal, *extra):
    return ["--robot", "spot", "--hostname", "127.0.0.1", "--model", str(bundle), "--goal", str(goal), "-q", *extra]


@pytest.mark.parametrize("extra, fragment", [
    (["--cert", "/nonexistent/ca.pem"], "spot.cert '/nonexistent/ca.pem' is not a file"),
    (["--cert", "/etc/*.pem"], "is not a file"),  # the SDK would take it as a glob
    (["--port", "70000"], "spot.port must be in [0, 65,535], not 70000: a TCP port"),
    (["--report", "/nonexistent/dir/report.json"], "--report /nonexistent/dir/report.json: the directory"),
    (["--record", "/nonexistent/dir/run.mcap"], "--record /nonexistent/dir/run.mcap: the directory"),
    (["--set", "safety.max_frame_age_s=.nan"], "safety.max_frame_age_s must be a finite number"),
    (["--set", "action.max_linear_speed=.inf"], "action.max_linear_speed must be a finite number"),
    (["--set", "loop.budget_ms=.inf"], "loop.budget_ms must be a finite number"),
    (["--set", "action.max_linear_speed=2.0"], "hard ceiling"),
], ids=["cert-missing", "cert-glob", "port", "report-dir", "record-dir", "nan-frame-age", "inf-speed", "inf-budget",
        "speed-ceiling"])
def test_a_bad_spot_argument_is_one_line_before_anything_connects(capsys, tiny_bundle, goal_dir, extra, fragment):
    one_line_error(capsys, main(spot(tiny_bundle, goal_dir, *extra)), fragment)


def test_a_report_path_that_is_a_directory_is_refused(capsys, tiny_bundle, goal_dir, tmp_path):
    one_line_error(capsys, main(spot(tiny_bundle, goal_dir, "--report", str(tmp_path))), "is a directory")


@pytest.mark.parametrize("change, fragment", [
    (lambda m: m.update(graphs=list(m["graphs"].values())), "graphs must be a mapping"),
    (lambda m: next(iter(m["graphs"].values())).update(file="../../etc/passwd"), "outside the bundle"),
    (lambda m: next(iter(m["graphs"].values())).update(file="/etc/passwd"), "outside the bundle"),
    (lambda m: m.pop("encoder"), "is incomplete"),
    (lambda m: m["input"].update(height=float("inf")), "input.height must be an integer, not inf"),
    (lambda m: m["graphs"]["encoder"].update(sha256=12345), "graphs.encoder.sha256 must be a string"),
    (lambda m: m["graphs"]["head"]["inputs"][0].pop("shape"), "graphs.head.inputs[0].shape is missing"),
    (lambda m: m.update(views=["front", "left"]), "graph head takes 4 views' tokens, the manifest names 2 views"),
    (lambda m: m["tokens"].update(shape=[4, 256, 2, 2]), "graph encoder gives tokens of [512, 2, 2]"),
    (lambda m: m["graphs"]["encoder"]["inputs"][0].update(dtype="complex"), "dtype must be one of"),
    (lambda m: m.update(views=[]), "views must not be empty"),
], ids=["graphs-list", "graph-dotdot", "graph-absolute", "no-encoder", "height-inf", "sha256-number",
        "input-without-shape", "views-disagree", "tokens-disagree", "unknown-dtype", "no-views"])
def test_a_malformed_manifest_is_one_line(capsys, broken_bundle, change, fragment):
    one_line_error(capsys, main(["--mock", "--model", str(broken_bundle(change)), "-q"]), fragment)


def test_a_teacher_bundle_is_refused_by_name_not_run(capsys, broken_bundle):
    from runtime.manifest import TEACHER_FORMAT

    teacher = broken_bundle(lambda m: m.update(format=TEACHER_FORMAT))
    one_line_error(capsys, main(["--mock", "--model", str(teacher), "-q"]),
                   "describes a teacher bundle (a detector and SAM2, no policy head): it labels recordings offline")


def test_a_truncated_int8_graph_is_one_line_not_a_protobuf_traceback(tmp_path):
    from configs.errors import UserError
    from runtime.int8_kernels import session_source

    graph = tmp_path / "encoder.onnx"
    graph.write_bytes(b"\x08\x07\x12\x04trunc")
    with pytest.raises(UserError, match="is not a readable ONNX graph"):
        session_source(graph, "gemm", 0)


def test_input_ending_at_the_credential_prompt_is_no_credentials_not_a_traceback(monkeypatch):
    class EndedTerminal:
        def isatty(self):
            return True

        def readline(self):
            return ""

    monkeypatch.setattr("sys.stdin", EndedTerminal())
    assert prompt_credentials() is None
