import json
import shutil

import numpy as np
import pytest

from configs.errors import UserError
from runtime.policy import Decision, Policy
from runtime.sessions import provider_name
from runtime.settings import InferenceConfig


@pytest.fixture
def bundle_copy(tiny_bundle, tmp_path):
    copy = tmp_path / "bundle"
    shutil.copytree(tiny_bundle, copy)
    return copy


def frames(seed=0, size=(64, 64)):
    rng = np.random.default_rng(seed)
    return {v: rng.integers(0, 256, (*size, 3), dtype=np.uint8) for v in ("front", "left", "right", "back")}


def test_a_bundle_loads_and_reports_the_provider_each_session_got(tiny_bundle):
    import onnxruntime as ort

    first = next(p for p in InferenceConfig().providers if p in ort.get_available_providers())  # CPU, but for
    policy = Policy.load(tiny_bundle, InferenceConfig(warmup_runs=1))  # onnxruntime-gpu or -openvino builds
    assert policy.step_graph and policy.providers == {"step": first, "goal": first}
    assert policy.views == ("front", "left", "right", "back") and policy.image_size == (64, 64)
    two = Policy.load(tiny_bundle, InferenceConfig(warmup_runs=1, step_graph=False))
    assert not two.step_graph and two.providers == {"encoder": first, "head": first}


class Counting:
    """A session stand-in that counts its runs."""

    def __init__(self, session):
        self.session, self.runs = session, 0

    def run(self, *args, **kwargs):
        self.runs += 1
        return self.session.run(*args, **kwargs)


def test_a_step_is_one_session_run_with_the_goal_state_computed_once(tiny_bundle):
    policy = Policy.load(tiny_bundle, InferenceConfig(warmup_runs=0))
    goal, step = Counting(policy._sessions["goal"]), Counting(policy._sessions["step"])
    policy._sessions.update(goal=goal, step=step)
    policy.set_goal(frames(1))
    assert (goal.runs, step.runs) == (1, 1)  # the goal views' tokens, then their goal state
    decision = policy.step(frames(2))
    policy.step(frames(3))
    assert (goal.runs, step.runs) == (1, 3)
    assert decision.logits.shape == (3, 3) and len(decision.classes) == 3
    assert np.allclose(decision.probabilities.sum(-1), 1.0)


def test_a_bundle_from_before_step_graphs_steps_its_encoder_and_head(bundle_copy):
    manifest = json.loads((bundle_copy / "manifest.json").read_text())
    for graph in ("step", "goal"):
        del manifest["graphs"][graph], manifest["io_names"][graph]
        (bundle_copy / f"{graph}.onnx").unlink()
    (bundle_copy / "manifest.json").write_text(json.dumps(manifest))
    policy = Policy.load(bundle_copy, InferenceConfig(warmup_runs=1))
    assert not policy.step_graph and set(policy.providers) == {"encoder", "head"}
    policy.set_goal(frames(1))
    assert policy.step(frames(2)).logits.shape == (3, 3)


def test_without_the_step_graph_a_step_encodes_only_the_current_views(tiny_bundle, monkeypatch):
    policy = Policy.load(tiny_bundle, InferenceConfig(warmup_runs=0, step_graph=False))
    policy.set_goal(frames(1))
    calls = []
    original = policy.encode
    monkeypatch.setattr(policy, "encode", lambda views, **kw: calls.append(len(views)) or original(views, **kw))
    policy.step(frames(2))
    policy.step(frames(3))
    assert calls == [4, 4]  # only the current views, once per step


def test_frames_of_another_size_and_greyscale_are_prepared(tiny_bundle):
    policy = Policy.load(tiny_bundle, InferenceConfig(warmup_runs=0))
    policy.set_goal(frames(1, (120, 160)))
    grey = {v: f[..., 0] for v, f in frames(2, (480, 640)).items()}
    assert policy.step(grey).logits.shape == (3, 3)


@pytest.mark.parametrize("step_graph", [True, False])
def test_the_policy_matches_a_manual_onnxruntime_run_of_encoder_and_head(tiny_bundle, step_graph):
    import onnxruntime as ort

    policy = Policy.load(tiny_bundle, InferenceConfig(warmup_runs=2, step_graph=step_graph))
    goal, current = frames(4), frames(5)
    policy.set_goal(goal)
    enc = ort.InferenceSession(str(tiny_bundle / "encoder.onnx"), providers=["CPUExecutionProvider"])
    head = ort.InferenceSession(str(tiny_bundle / "head.onnx"), providers=["CPUExecutionProvider"])
    stack = lambda fs: np.stack([fs[v] for v in ("front", "left", "right", "back")])  # noqa: E731
    tokens = lambda fs: enc.run(None, {"views": stack(fs)})[0][None]  # noqa: E731
    expected = head.run(None, {"current_tokens": tokens(current), "goal_tokens": tokens(goal)})[0][0]
    assert np.allclose(policy.step(current).logits, expected, atol=1e-5)


def test_decisions_pick_the_top_class_of_each_head():
    decision = Decision.from_logits(np.array([[0, 0, 3.0], [2.0, 0, 0], [0, 1.0, 0]]))
    assert decision.classes == (2, 0, 1)
    assert 0.33 < decision.confidence < 0.6


def test_a_missing_bundle_is_refused(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        Policy.load(tmp_path / "nope")


def test_a_tampered_graph_is_refused(bundle_copy):
    with open(bundle_copy / "encoder.onnx", "ab") as handle:
        handle.write(b"\0")
    with pytest.raises(UserError, match="sha256"):
        Policy.load(bundle_copy)


def test_a_manifest_from_another_format_version_is_refused(bundle_copy):
    manifest = json.loads((bundle_copy / "manifest.json").read_text())
    manifest["format"] = "lastmeter.bundle/0"
    (bundle_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="lastmeter.bundle/0"):
        Policy.load(bundle_copy)


@pytest.mark.parametrize("graph", ["encoder", "step"])
def test_a_manifest_whose_input_shape_disagrees_with_the_graph_is_refused(bundle_copy, graph):
    manifest = json.loads((bundle_copy / "manifest.json").read_text())
    manifest["graphs"][graph]["inputs"][0]["shape"] = ["batch", 96, 96, 3]
    (bundle_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match=rf"disagrees with itself \(graph {graph} takes views of \[96, 96, 3\], the manifest's input is \[64, 64, 3\]\)"):
        Policy.load(bundle_copy, InferenceConfig(step_graph=graph == "step"))
    manifest["input"].update(height=96, width=96)  # consistent with itself, not with the graphs it names
    for name in ("encoder", "step"):
        manifest["graphs"][name]["inputs"][0]["shape"] = ["batch", 96, 96, 3]
    (bundle_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="manifest says"):
        Policy.load(bundle_copy, InferenceConfig(step_graph=graph == "step"))


def test_unavailable_providers_are_skipped_and_none_at_all_is_an_error(tiny_bundle):
    policy = Policy.load(tiny_bundle, InferenceConfig(providers=("NoSuchExecutionProvider", "CPUExecutionProvider"), warmup_runs=0))
    assert policy.providers["step"] == "CPUExecutionProvider"
    with pytest.raises(UserError, match="none of the execution providers"):
        Policy.load(tiny_bundle, InferenceConfig(providers=("NoSuchExecutionProvider",)))


def test_an_fp16_bundle_is_refused_where_only_the_cpu_provider_is_left():
    from runtime.sessions import provider_list
    from runtime.settings import InferenceConfig

    config = InferenceConfig(providers=("CPUExecutionProvider",))
    assert provider_list(config, "int8") == ["CPUExecutionProvider"]
    with pytest.raises(UserError, match="this bundle is fp16, for TensorRT or CUDA"):
        provider_list(config, "fp16")


class OpenVinoRefuses:
    """onnxruntime as built with OpenVINO, whose provider refuses every graph: the sessions it is
    asked for, with their providers, and real CPU sessions for the rest."""

    def __init__(self, monkeypatch):
        import onnxruntime as ort

        self.real, self.calls = ort.InferenceSession, []
        monkeypatch.setattr(ort, "get_available_providers", lambda: ["OpenVINOExecutionProvider", "CPUExecutionProvider"])
        monkeypatch.setattr(ort, "InferenceSession", self)

    def __call__(self, source, options, providers):
        self.calls.append((source, providers))
        if provider_name(providers[0]) == "OpenVINOExecutionProvider":
            raise RuntimeError("OpenVINO-EP: unsupported operator Foo\nwith more lines")
        return self.real(source, options, providers=providers)


def test_openvino_runs_in_fp32_arithmetic_with_the_configured_threads_and_device(monkeypatch):
    import onnxruntime as ort

    from runtime.sessions import provider_list

    monkeypatch.setattr(ort, "get_available_providers", lambda: ["OpenVINOExecutionProvider", "CPUExecutionProvider"])
    assert provider_list(InferenceConfig(threads=2)) == [
        ("OpenVINOExecutionProvider", {"device_type": "CPU", "precision": "FP32", "num_of_threads": "2"}),
        "CPUExecutionProvider"]
    (openvino, _) = provider_list(InferenceConfig(openvino_device="GPU"))
    assert openvino == ("OpenVINOExecutionProvider", {"device_type": "GPU", "precision": "FP32"})


def test_a_graph_the_first_provider_refuses_opens_on_the_next_one(monkeypatch, tiny_bundle, caplog):
    refusing = OpenVinoRefuses(monkeypatch)
    policy = Policy.load(tiny_bundle, InferenceConfig(warmup_runs=0))
    assert policy.providers == {"step": "CPUExecutionProvider", "goal": "CPUExecutionProvider"}
    assert [provider_name(providers[0]) for _, providers in refusing.calls] == [
        "OpenVINOExecutionProvider", "CPUExecutionProvider"] * 2
    assert "step cannot be opened on OpenVINOExecutionProvider (OpenVINO-EP: unsupported operator Foo): trying " \
           "CPUExecutionProvider" in caplog.text
    policy.set_goal(frames(1))
    assert policy.step(frames(2)).logits.shape == (3, 3)


def test_a_graph_no_provider_can_open_is_a_one_line_error(monkeypatch, tiny_bundle):
    OpenVinoRefuses(monkeypatch)
    with pytest.raises(UserError, match=r"onnxruntime cannot load .*step.onnx: OpenVINO-EP: unsupported operator Foo$"):
        Policy.load(tiny_bundle, InferenceConfig(providers=("OpenVINOExecutionProvider",)))
