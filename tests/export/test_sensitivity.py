"""Per-layer int8 sensitivity: each convolution measured alone, the costliest kept in fp32."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from export.calibration import Frames, load_frames
from export.graphs import ENCODER_INPUT
from export.quantize import quantize_static_encoder
from export.sensitivity import keep_fp32, layer_costs, quantized_convs
from tests.conftest import tiny_policy
from tests.export.test_precision import VIEWS, exported_graphs


def tokens(model, views):
    session = ort.InferenceSession(model.SerializeToString() if isinstance(model, onnx.ModelProto) else str(model),
                                   providers=["CPUExecutionProvider"])
    return session.run(None, {ENCODER_INPUT: views})[0]


@pytest.fixture(scope="module")
def quantized(tmp_path_factory, images_dir):
    """A tiny ResNet18-uni's fp32 graphs, its frames, and its static-int8 encoder."""
    tmp_path = tmp_path_factory.mktemp("sensitivity")
    policy = tiny_policy("resnet18", seed=4)
    graphs = exported_graphs(policy, tmp_path)
    frames = load_frames(images_dir, VIEWS, policy.config.image_size, limit=8)
    qdq = tmp_path / "encoder.int8.onnx"
    quantize_static_encoder(graphs["encoder"], qdq, frames, "minmax", 8)
    return policy, graphs, frames, qdq


@pytest.mark.slow  # calibrates an int8 ResNet graph: 9 s here
def test_convolutions_kept_in_fp32_leave_the_rest_of_the_int8_graph_as_calibrated(quantized):
    _, graphs, frames, qdq = quantized
    model = onnx.load(str(qdq))
    convs = quantized_convs(model)
    assert len(convs) >= 5 and convs == [n.name for n in model.graph.node if n.name in convs]

    first = keep_fp32(model, {convs[0]})
    onnx.checker.check_model(first)
    assert quantized_convs(first) == convs[1:] and quantized_convs(model) == convs, "the original is left alone"
    quantize_ops = sum(n.op_type == "QuantizeLinear" for n in model.graph.node)
    assert sum(n.op_type == "QuantizeLinear" for n in first.graph.node) == quantize_ops - 1, "its input's Q/DQ pair"

    # the mean over every frame: the largest single difference is set by the activations' own Q/DQ pairs,
    # which stay, and which of the two it favours depends on the CPU's int8 kernel
    views = np.concatenate(frames.views)
    fp32, int8, none = tokens(graphs["encoder"], views), tokens(model, views), tokens(keep_fp32(model, set(convs)), views)
    assert np.abs(none - fp32).mean() < np.abs(int8 - fp32).mean(), "no int8 convolution: closer to fp32"


@pytest.mark.slow  # builds and steps one int8 graph per convolution: 20 sessions, 12 s here
def test_each_convolution_is_costed_alone_and_the_costliest_come_first(quantized):
    from export.sessions import check_session

    policy, graphs, frames, qdq = quantized
    few = Frames(frames.views[:3], frames.goals[:3], frames.source)
    costs = layer_costs(qdq, check_session(graphs["encoder"], 1, None), check_session(graphs["head"], 1, None),
                        policy.config.token_shape, few, threads=1)
    assert sorted(c.node for c in costs) == sorted(quantized_convs(onnx.load(str(qdq))))
    keys = [(-c.agreement_lost, -c.mean_logit_diff) for c in costs]
    assert keys == sorted(keys) and all(0 <= c.agreement_lost <= 1 and c.mean_logit_diff >= 0 for c in costs)
    assert max(c.mean_logit_diff for c in costs) > 0, "a convolution in int8 moves the logits"
