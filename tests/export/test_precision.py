"""``lm-export --precision int8 / fp16``: quantized bundles that ship only when they act like fp32."""

import json

import numpy as np
import onnx
import pytest

from export.calibration import load_frames
from export.quantize import lower_precision
from export.settings import QuantizationConfig
from policy import save_checkpoint
from runtime import int8_kernels
from runtime.policy import Policy
from runtime.recording import EpisodeRecorder
from runtime.settings import InferenceConfig
from tests.conftest import tiny_policy
from tests.export.conftest import room_image
from tests.export.test_export_cli import assert_one_line_error, run_cli

VIEWS = ("front", "left", "right", "back")
# An untrained tiny policy's decisions are near ties, so its int8 bundle steps fp32 nearly always,
# and at 64x64 its step time is noise: the tests of other things turn the two gates off, and time
# 10 steps for the report instead of 60 (the speed gate, which reads them, is off).
NO_GATES = ("--set", "quantization.max_fallback_rate=1", "--set", "quantization.min_speedup=0",
            "--set", "quantization.latency_runs=10")


def write_episode(path, rng, steps=4):
    with EpisodeRecorder(path) as recorder:
        recorder.views("goal", {v: room_image(rng) for v in VIEWS}, 0.0)
        for k in range(steps):
            recorder.views("cam", {v: room_image(rng) for v in VIEWS}, 0.1 * (k + 1))
            recorder.json("/decision", {"step": k, "classes": [1, 1, 1]}, 0.1 * (k + 1))


def test_int8_bundle_is_quantized_checked_and_runs_like_fp32(capsys, resnet_checkpoint, images_dir, tmp_path):
    code, out, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "int8", "--precision", "int8",
                             "--calibration", images_dir, "-q", *NO_GATES)
    assert code == 0, err
    assert "int8: feature cosine" in out and "step p50 / p99 int8 " in out
    manifest = json.loads((tmp_path / "int8" / "manifest.json").read_text())
    assert manifest["precision"] == "int8"
    report = manifest["quantization"]
    assert report["passed"] and report["min_feature_cosine"] >= 0.99 and report["all_three_agreement"] >= 0.99
    assert report["head_precision"] == "fp32" and report["samples"] == 6
    assert "weights fine-tuned" in report["encoder_method"]
    assert report["finetune"].startswith("int8 weights fine-tuned on 6 calibration samples")
    # p50 and p99 of the step as it steps, of int8 alone and of fp32, timed side by side
    assert set(report["latency_ms"]) == set(report["latency_p99_ms"]) == {"fp32", "int8", "int8_alone"}
    assert all(report["latency_p99_ms"][k] >= report["latency_ms"][k] > 0 for k in report["latency_ms"])
    ops = {node.op_type for node in onnx.load(str(tmp_path / "int8" / "encoder.onnx")).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    assert not list((tmp_path / "int8").glob("*.int8.onnx")), "only the bundle's own graphs are shipped"
    # by default it also ships the fp32 encoder for its near ties, and says how often they came
    assert report["fallback_margin"] == 0.05 and 0 <= report["fallback_rate"] <= 1
    assert report["alone_agreement"] <= report["all_three_agreement"]
    assert {"fallback_encoder", "fallback_step"} <= set(manifest["graphs"])
    fp32_ops = {node.op_type for node in onnx.load(str(tmp_path / "int8" / "encoder.fp32.onnx")).graph.node}
    assert "QuantizeLinear" not in fp32_ops

    # lm-run says at start-up what share of steps the bundle expects to fall back, and its timings
    from types import SimpleNamespace

    from runtime.cli import load_policy
    from runtime.settings import RuntimeConfig

    said = []
    load_policy(SimpleNamespace(model=str(tmp_path / "int8")), RuntimeConfig(), said.append)
    expected = f"expect about {report['fallback_rate']:.1%} of steps to run fp32 as well"
    assert any(expected in line and "int8 alone" in line and "held-out samples" in line for line in said), said

    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "fp32", "-q")
    assert code == 0, err
    int8, fp32 = Policy.load(tmp_path / "int8"), Policy.load(tmp_path / "fp32")
    assert fp32.manifest.precision_note(fallback_open=False) is None
    assert "stepped alone (inference.int8_fallback=false)" in int8.manifest.precision_note(fallback_open=False)
    assert fp32.manifest.precision == "fp32" and int8.manifest.precision == "int8"
    rng = np.random.default_rng(5)
    goal = {v: room_image(rng) for v in VIEWS}
    int8.set_goal(goal)
    fp32.set_goal(goal)
    frames = {v: room_image(rng) for v in VIEWS}
    assert int8.step(frames).classes == fp32.step(frames).classes

    # the same bundle with its convolutions on onnxruntime's QGEMM kernel steps to the same logits
    cpu = {"providers": ("CPUExecutionProvider",), "int8_saturation_guard": "off"}
    for graphs in (cpu, {**cpu, "step_graph": False}):
        indirect = Policy.load(tmp_path / "int8", InferenceConfig(int8_conv="indirect", **graphs))
        gemm = Policy.load(tmp_path / "int8", InferenceConfig(int8_conv="gemm", int8_gemm_min_depth=0, **graphs))
        assert indirect.int8_routing == {}
        ((graph, routing),) = gemm.int8_routing.items()
        assert graph == ("step" if graphs.get("step_graph", True) else "encoder") and routing.routed > 0
        indirect.set_goal(goal)
        gemm.set_goal(goal)
        np.testing.assert_allclose(gemm.step(frames).logits, indirect.step(frames).logits, atol=1e-4)

    # the saturation guard gives the convolution on the image (input zero point about 128) uint8
    # weights, so that it runs the exact uint8 x uint8 kernel; lm-run says so at start-up
    from runtime.cli import kernel_note

    guarded = Policy.load(tmp_path / "int8", InferenceConfig(**{**cpu, "int8_saturation_guard": "on"}))
    assert guarded.int8_routing["step"] == int8_kernels.Routing(routed=0, kept=0, exact=1)
    note = kernel_note("step", guarded.int8_routing["step"], InferenceConfig(int8_saturation_guard="on"))
    assert note.startswith("step: 1 with an offset input on its exact uint8 x uint8 kernel") and "QGEMM" not in note
    guarded.set_goal(goal)
    assert guarded.step(frames).logits.shape == (3, 3)

    # the zero-point trick is for onnxruntime's own kernels: a provider before it gets the graph as written
    import onnxruntime as ort

    from tests.runtime.test_policy import OpenVinoRefuses

    with pytest.MonkeyPatch.context() as patch:
        refusing = OpenVinoRefuses(patch)
        gemm = Policy.load(tmp_path / "int8", InferenceConfig(int8_conv="gemm", int8_gemm_min_depth=0, warmup_runs=0))
    (on_openvino, _), (on_cpu, _) = refusing.calls[:2]  # the step graph's two tries
    assert on_openvino == str(tmp_path / "int8" / "step.onnx") and isinstance(on_cpu, bytes)
    assert gemm.int8_routing["step"].routed > 0 and gemm.providers["step"] == "CPUExecutionProvider"
    assert ort.InferenceSession is refusing.real


@pytest.mark.skipif("OpenVINOExecutionProvider" not in __import__("onnxruntime").get_available_providers(),
                    reason="this onnxruntime is not the onnxruntime-openvino build")
def test_an_int8_bundle_on_openvino_acts_like_on_the_cpu_provider(capsys, resnet_checkpoint, images_dir, tmp_path):
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "int8", "--precision", "int8",
                           "--calibration", images_dir, "-q", *NO_GATES)
    assert code == 0, err
    rng = np.random.default_rng(7)
    goal, frames = {v: room_image(rng) for v in VIEWS}, {v: room_image(rng) for v in VIEWS}
    decisions = []
    for providers in (("OpenVINOExecutionProvider", "CPUExecutionProvider"), ("CPUExecutionProvider",)):
        policy = Policy.load(tmp_path / "int8", InferenceConfig(providers=providers))
        assert set(policy.providers.values()) == {providers[0]}
        policy.set_goal(goal)
        decisions.append(policy.step(frames))
    assert decisions[0].classes == decisions[1].classes
    np.testing.assert_allclose(decisions[0].logits, decisions[1].logits, atol=0.05)


def test_int8_that_fails_its_checks_is_not_written(capsys, resnet_checkpoint, images_dir, tmp_path):
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--precision", "int8",
                           "--calibration", images_dir, "-q", "--set", "quantization.min_feature_cosine=1.0")
    assert_one_line_error(code, err, "fails its checks, not written: feature cosine")
    assert not (tmp_path / "b").exists()
    assert not list(tmp_path.iterdir()), "no half-written bundle is left behind"


def test_an_untrained_policys_int8_bundle_is_refused_for_falling_back_on_most_steps(capsys, resnet_checkpoint,
                                                                                    images_dir, tmp_path):
    """The case that used to ship with fallback_rate 1.0: every step an int8 step and then an fp32 one."""
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--precision", "int8",
                           "--calibration", images_dir, "-q", "--set", "quantization.finetune_epochs=0")
    assert_one_line_error(code, err, "the fp32 fallback ran on ")
    assert "above quantization.max_fallback_rate 10%" in err and "--set quantization.max_fallback_rate=X" in err
    assert "lower --set quantization.fallback_margin (now 0.05;" in err  # the other way: fewer steps in fp32
    assert not list(tmp_path.iterdir()), "nothing is written"


def test_an_int8_bundle_that_is_not_faster_than_fp32_is_refused_with_the_figures(capsys, resnet_checkpoint,
                                                                                  images_dir, tmp_path):
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--precision", "int8",
                           "--calibration", images_dir, "-q", "--set", "quantization.finetune_epochs=0",
                           "--set", "quantization.max_fallback_rate=1", "--set", "quantization.min_speedup=1000")
    assert_one_line_error(code, err, "its step, fallback included, takes ")
    assert "below quantization.min_speedup 1000x" in err and "the fp32 bundle is the faster one here" in err
    assert "--set quantization.min_speedup=0" in err and "min_action_agreement" not in err
    assert not list(tmp_path.iterdir())


def test_the_most_sensitive_convolutions_can_be_kept_in_fp32(capsys, resnet_checkpoint, images_dir, tmp_path):
    from export.sensitivity import quantized_convs

    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--precision", "int8", "--calibration",
                           images_dir, "-q", "--set", "quantization.finetune_epochs=0", "--set",
                           "quantization.fp32_layers=2", "--set", "quantization.min_action_agreement=0.01", *NO_GATES)
    assert code == 0, err
    report = json.loads((tmp_path / "b" / "manifest.json").read_text())["quantization"]
    costs = report["layer_costs"]
    assert report["fp32_layers"] == [cost["node"] for cost in costs[:2]]
    assert "2 most sensitive convolutions in fp32" in report["encoder_method"]
    left = quantized_convs(onnx.load(str(tmp_path / "b" / "encoder.onnx")))
    assert len(left) == len(costs) - 2 and not set(report["fp32_layers"]) & set(left)


# A manifest's quantization entry as lm-export wrote it before the fallback and speed gates.
REPORT_BEFORE_THE_GATES = {
    "precision": "int8", "encoder_method": "static", "head_precision": "fp32", "samples": 10,
    "calibration_images": 40, "frames": "f", "min_feature_cosine": 0.995, "mean_feature_cosine": 0.998,
    "head_agreement": {"x": 1.0, "y": 1.0, "yaw": 1.0}, "all_three_agreement": 1.0,
    "median_abs_logit_diff": 0.01, "min_feature_cosine_required": 0.99, "min_agreement_required": 0.99,
    "latency_ms": {"fp32": 10.0, "int8": 30.0}, "provider": "CPUExecutionProvider",
    "fallback_margin": 0.3, "fallback_rate": 1.0, "alone_agreement": 0.9}


def test_reports_from_before_the_gates_are_judged_as_they_were():
    from export.quantize import PrecisionReport

    old = REPORT_BEFORE_THE_GATES
    report = PrecisionReport.from_dict(old)
    assert report.passed and report.latency_clause() == "int8 30.0 ms, fp32 10.0 ms"
    gated = PrecisionReport.from_dict({**old, "max_fallback_rate_allowed": 0.1, "min_speedup_required": 1.0})
    assert not gated.passed and "fallback ran on 100.0%" in gated.failure() and "0.33x" in gated.failure()


def test_a_refused_static_int8_encoder_is_told_the_recipe_measured_to_pass():
    """The head trained on int8's error with percentile calibration: where lm-bench met 99% on MAP 2."""
    from export.quantize import PrecisionReport

    disagreeing = {**REPORT_BEFORE_THE_GATES, "all_three_agreement": 0.95}
    static = PrecisionReport.from_dict({**disagreeing, "encoder_method": "static QDQ per-channel (minmax calibration)"})
    assert not static.passed and "lm-train --int8-noise 4" in static.remedy()
    assert "--set quantization.method=percentile" in static.remedy()
    dynamic = PrecisionReport.from_dict({**disagreeing, "encoder_method": "dynamic int8 (MatMul/Gemm)",
                                         "calibration_images": 0})  # as lm-export writes it for DINOv2
    assert not dynamic.passed and "--int8-noise" not in dynamic.remedy(), "DINOv2 calibrates nothing"
    assert "calibrate on frames" in static.remedy() and "calibrate on frames" not in dynamic.remedy()


def test_int8_needs_calibration_frames_and_calibration_needs_int8(capsys, resnet_checkpoint, images_dir, tmp_path):
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--precision", "int8")
    assert_one_line_error(code, err, "needs real frames to calibrate and check on: pass --calibration")
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--calibration", images_dir)
    assert_one_line_error(code, err, "--calibration is for --precision int8 or fp16")
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--precision", "int8",
                           "--calibration", tmp_path / "nothing-here")
    assert_one_line_error(code, err, "does not exist")


def test_fp16_is_refused_on_a_machine_without_gpu_providers(capsys, resnet_checkpoint, images_dir, tmp_path):
    import onnxruntime

    if {"CUDAExecutionProvider", "TensorrtExecutionProvider"} & set(onnxruntime.get_available_providers()):
        pytest.skip("this onnxruntime has a GPU provider")
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--precision", "fp16",
                           "--calibration", images_dir)
    assert_one_line_error(code, err, "fp16 is for the GPU providers (TensorRT, CUDA)")
    assert "use --precision int8" in err


def test_gsam2_head_bundles_stay_fp32(capsys, tmp_path, images_dir):
    checkpoint = save_checkpoint(tiny_policy("gsam2-head"), tmp_path / "gsam2.pt")
    code, _, err = run_cli(capsys, checkpoint, "-o", tmp_path / "b", "--precision", "int8", "--calibration", images_dir)
    assert_one_line_error(code, err, "applies to ResNet18 and DINOv2 bundles")


def test_calibration_frames_come_from_recorded_episodes_with_their_goals(tmp_path):
    rng = np.random.default_rng(1)
    for index in range(3):
        write_episode(tmp_path / f"episode_{index}.mcap", rng)
    frames = load_frames(tmp_path, VIEWS, (32, 48), limit=6)
    assert frames.views.shape == (6, 4, 32, 48, 3) and frames.goals.shape == (6, 4, 32, 48, 3)
    assert frames.views.dtype == np.uint8
    # The samples of one episode share its goal; different episodes have different goals.
    assert len({frames.goals[i].tobytes() for i in range(6)}) == 3
    calibration, holdout = frames.split(0.5)
    assert len(calibration) == 3 and len(holdout) == 3
    assert calibration.images().shape[0] == 3 * 4 + len({g.tobytes() for g in calibration.goals}) * 4


def test_episodes_without_this_bundles_views_are_refused(tmp_path):
    from configs.errors import UserError

    write_episode(tmp_path / "episode.mcap", np.random.default_rng(2))
    with pytest.raises(UserError, match="no goal views for top"):
        load_frames(tmp_path, ("front", "top"), (32, 32), limit=4)


def test_a_folder_of_too_few_images_is_refused(tmp_path, images_dir):
    from configs.errors import UserError

    import shutil

    for file in sorted(images_dir.iterdir())[:5]:
        shutil.copy(file, tmp_path)
    with pytest.raises(UserError, match="pass 8 images or more"):
        load_frames(tmp_path, VIEWS, (64, 64), limit=10)


def exported_graphs(policy, tmp_path):
    from export.graphs import export_encoder, export_head

    return {"encoder": export_encoder(policy, tmp_path / "encoder.onnx", 18),
            "head": export_head(policy, tmp_path / "head.onnx", 18)}


def test_dinov2_gets_dynamic_int8_and_the_head_int8_only_if_it_passes(tmp_path, images_dir):
    policy = tiny_policy("dinov2-s", seed=1)
    graphs = exported_graphs(policy, tmp_path)
    frames = load_frames(images_dir, VIEWS, policy.config.image_size, limit=12)
    settings = QuantizationConfig(head=True, latency_runs=2, max_fallback_rate=1.0, min_speedup=0.0,
                                  weight_rounding="learned")
    lowered, report = lower_precision("int8", "dinov2-s", graphs, policy.config.token_shape, frames, settings)
    assert report.encoder_method.startswith("dynamic int8")
    assert "weight_rounding=learned is for static int8" in report.encoder_method, "says that it did not apply"
    ops = {node.op_type for node in onnx.load(str(lowered["encoder"])).graph.node}
    assert "MatMulInteger" in ops and "ConvInteger" not in ops, "convolutions stay fp32"
    assert report.min_feature_cosine > 0.9
    if report.head_precision == "int8":
        assert report.passed and lowered["head"].name == "head.int8.onnx"
    else:
        assert "head kept in fp32" in report.note and lowered["head"] == graphs["head"]


def test_fp16_conversion_keeps_the_graphs_contract(tmp_path, images_dir):
    policy = tiny_policy("resnet18", seed=4)
    graphs = exported_graphs(policy, tmp_path)
    frames = load_frames(images_dir, VIEWS, policy.config.image_size, limit=8)
    # The CPU provider runs fp16 graphs (slowly): enough to check what the conversion computes.
    lowered, report = lower_precision("fp16", "resnet18", graphs, policy.config.token_shape, frames,
                                      QuantizationConfig(latency_runs=2), providers=["CPUExecutionProvider"])
    model = onnx.load(str(lowered["encoder"]))
    assert model.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.UINT8
    assert model.graph.output[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    assert any(t.data_type == onnx.TensorProto.FLOAT16 for t in model.graph.initializer)
    assert report.head_precision == "fp16" and report.min_feature_cosine > 0.99


@pytest.mark.parametrize("method", ["percentile", "entropy"])
def test_histogram_calibration_works_when_the_batches_do_not_divide_the_images(capsys, resnet_checkpoint,
                                                                             images_dir, tmp_path, method):
    """onnxruntime's histogram calibrators stack the batches: a short last batch used to crash them."""
    code, out, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "b", "--precision", "int8",
                             "--calibration", images_dir, "-q", "--set", f"quantization.method={method}",
                             "--set", "quantization.batch=5", "--set", "quantization.min_action_agreement=0.01",
                             "--set", "quantization.finetune_epochs=0", *NO_GATES)
    assert code == 0, err
    report = json.loads((tmp_path / "b" / "manifest.json").read_text())["quantization"]
    assert method in report["encoder_method"] and report["calibration_images"] % 5 != 0
    assert "fine-tuned" not in report["encoder_method"] and report["finetune"] == "", "finetune_epochs=0: as rounded"
    if method == "entropy":  # and without a fallback margin, int8 alone: no fp32 graphs
        code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "alone", "--precision", "int8",
                               "--calibration", images_dir, "-q", "--set", "quantization.min_action_agreement=0.01",
                               "--set", "quantization.finetune_epochs=0", "--set", "quantization.fallback_margin=0",
                               "--set", "quantization.min_speedup=0")
        assert code == 0, err
        manifest = json.loads((tmp_path / "alone" / "manifest.json").read_text())
        assert not {"fallback_encoder", "fallback_step"} & set(manifest["graphs"])
        assert manifest["quantization"]["fallback_margin"] == 0 and manifest["quantization"]["alone_agreement"] is None
        assert Policy.load(tmp_path / "alone", InferenceConfig(warmup_runs=0)).fallback_margin == 0


def test_an_int8_near_tie_is_stepped_by_the_fp32_encoder(capsys, resnet_checkpoint, images_dir, tmp_path):
    """Below the bundle's margin a step is the fp32 bundle's, goal included; a margin no decision
    clears sends every step there, so the checks see fp32's actions."""
    from runtime.policy import decision_margin
    from runtime.report import fallback_counts

    code, out, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "int8", "--precision", "int8",
                             "--calibration", images_dir, "-q", "--set", "quantization.fallback_margin=1000",
                             "--set", "quantization.finetune_epochs=0", *NO_GATES)
    assert code == 0, err
    assert "fp32 fallback below a margin of 1000 on 100.0% of them" in out
    report = json.loads((tmp_path / "int8" / "manifest.json").read_text())["quantization"]
    assert report["fallback_rate"] == 1.0 and report["all_three_agreement"] == 1.0
    code, _, err = run_cli(capsys, resnet_checkpoint, "-o", tmp_path / "fp32", "-q")
    assert code == 0, err
    rng = np.random.default_rng(11)
    goal = {v: room_image(rng) for v in VIEWS}
    frames = [{v: room_image(rng) for v in VIEWS} for _ in range(2)]
    fp32 = Policy.load(tmp_path / "fp32", InferenceConfig(warmup_runs=0))
    fp32.set_goal(goal)
    expected = [fp32.step(f).logits for f in frames]
    for step_graph in (True, False):
        int8 = Policy.load(tmp_path / "int8", InferenceConfig(step_graph=step_graph))
        assert int8.fallback_margin == 1000 and int8.steps == 0, "warm-up is not counted"
        int8.set_goal(goal)
        for f, logits in zip(frames, expected):
            np.testing.assert_allclose(int8.step(f).logits, logits, atol=1e-5)
        assert fallback_counts(int8) == {"margin": 1000, "steps": 2, "fallback_steps": 2}
        int8.reset_counts()
        assert (int8.steps, int8.fallback_steps) == (0, 0)

    alone = Policy.load(tmp_path / "int8", InferenceConfig(int8_fallback=False, warmup_runs=0))
    alone.set_goal(goal)
    logits = alone.step(frames[0]).logits
    assert alone.fallback_margin == 0 and "fallback_step" not in alone.providers and fallback_counts(alone) is None
    assert np.abs(logits - expected[0]).max() > 1e-4, "int8 alone: its own logits, not fp32's"
    assert decision_margin(np.array([[0.0, 0.5, 0.1], [2.0, 0.0, 0.0], [0.0, 0.0, 0.3]])) == pytest.approx(0.3)


def test_the_fallback_margin_is_checked():
    with pytest.raises(ValueError, match="fallback_margin must be >= 0, not -0.1"):
        QuantizationConfig(fallback_margin=-0.1)


def test_even_batches_split_the_images_exactly():
    from export.quantize import even_batch

    assert even_batch(24, 8) == 8 and even_batch(26, 8) == 2 and even_batch(7, 8) == 7 and even_batch(13, 8) == 1


@pytest.mark.parametrize("method", ["minmax", "percentile"])
def test_calibrating_in_chunks_gives_the_ranges_of_one_pass(capsys, monkeypatch, resnet_checkpoint, images_dir,
                                                            tmp_path, method):
    """The images are fed in ranges so onnxruntime never holds all their activations: minmax merges
    them exactly, percentile's growing histogram within a bin (2048 bins a range: 0.05%)."""
    from onnx import numpy_helper

    from export.quantize import _Images

    ranges = []
    set_range = _Images.set_range

    def recorded_set_range(self, start_index, end_index):
        ranges.append((start_index, end_index))
        set_range(self, start_index, end_index)

    monkeypatch.setattr(_Images, "set_range", recorded_set_range)

    def activation_scales(chunk):
        ranges.clear()
        out = tmp_path / f"chunk{chunk}"
        code, out_text, err = run_cli(capsys, resnet_checkpoint, "-o", out, "--precision", "int8", "--calibration",
                                      images_dir, "-q", "--set", f"quantization.chunk_images={chunk}",
                                      "--set", f"quantization.method={method}", "--set", "quantization.batch=4",
                                      "--set", "quantization.min_action_agreement=0.01",
                                      "--set", "quantization.finetune_epochs=0", *NO_GATES)
        assert code == 0, err
        assert "Collecting tensor data" not in out_text, "onnxruntime's calibration prints stay out of the report"
        model = onnx.load(str(out / "encoder.onnx"))
        initializers = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
        scales = {n.output[0]: float(initializers[n.input[1]]) for n in model.graph.node if n.op_type == "QuantizeLinear"}
        return scales, len(ranges) - 1  # the reader's own first call is not onnxruntime's

    (chunked, fed_chunked), (whole, fed_whole) = activation_scales(4), activation_scales(10_000)
    assert fed_chunked > 2 and fed_whole == 1
    assert len(chunked) > 5 and chunked.keys() == whole.keys()
    if method == "minmax":
        assert chunked == whole
    else:
        for name, scale in whole.items():
            assert chunked[name] == pytest.approx(scale, rel=1e-3), name
