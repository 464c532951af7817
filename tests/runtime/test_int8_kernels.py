"""An int8 graph's convolutions moved to onnxruntime's QGEMM kernel compute what they did before."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from runtime import int8_kernels
from runtime.int8_kernels import guards_saturation, resolve, route_offset_inputs_to_u8u8, route_to_qgemm, session_source

AMX_CPUINFO = "processor\t: 0\nflags\t\t: fpu sse avx512f avx512_vnni amx_bf16 amx_tile amx_int8\n"
VNNI_CPUINFO = "processor\t: 0\nflags\t\t: fpu sse avx512f avx512_vnni\n"


def quantized(graph, path, rng, shape, low=None):
    """``graph`` saved and quantized to static QDQ as lm-export does it (per-channel int8 weights, uint8
    activations, minmax on four batches of ``shape``: normal, or uniform in [low, 1) given ``low``)."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    fp32 = path.with_suffix(".fp32.onnx")
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(fp32))
    draw = (lambda: rng.normal(size=shape)) if low is None else (lambda: rng.uniform(low, 1, size=shape))
    batches = iter([{"x": draw().astype(np.float32)} for _ in range(4)])

    class Reader:
        def get_next(self):
            return next(batches, None)

    quantize_static(str(fp32), str(path), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    calibrate_method=CalibrationMethod.MinMax)
    return path


def int8_convs(path, rng):
    """A static-QDQ graph as lm-export writes them: a 3x3 convolution (K = 8*3*3 = 72) into a 1x1 (K = 16)."""
    w1 = numpy_helper.from_array(rng.normal(size=(16, 8, 3, 3)).astype(np.float32), "w1")
    w2 = numpy_helper.from_array(rng.normal(size=(4, 16, 1, 1)).astype(np.float32), "w2")
    graph = helper.make_graph(
        [helper.make_node("Conv", ["x", "w1"], ["h"], pads=[1, 1, 1, 1]), helper.make_node("Relu", ["h"], ["r"]),
         helper.make_node("Conv", ["r", "w2"], ["y"])],
        "convs", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [2, 8, 12, 12])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2, 4, 12, 12])], [w1, w2])
    return quantized(graph, path, rng, (2, 8, 12, 12))


def weight_zero_points(model):
    initializers = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    return {node.input[0]: initializers[node.input[2]] for node in model.graph.node
            if node.op_type == "DequantizeLinear" and node.input[0] in initializers
            and initializers[node.input[0]].ndim == 4}


def run(source, x):
    return ort.InferenceSession(source, providers=["CPUExecutionProvider"]).run(None, {"x": x})[0]


def test_deep_enough_convolutions_move_to_qgemm_by_their_zero_points(tmp_path):
    path = int8_convs(tmp_path / "convs.onnx", np.random.default_rng(0))
    before = onnx.load(str(path))
    assert all(not zp.any() for zp in weight_zero_points(before).values()), "lm-export's weights are symmetric"

    model = onnx.load(str(path))
    routing = route_to_qgemm(model, min_depth=64)
    assert (routing.routed, routing.kept) == (1, 1)  # the 3x3 (K 72) moves, the 1x1 (K 16) stays
    zero_points = weight_zero_points(model)
    assert sorted(int(zp.min()) for zp in zero_points.values()) == [-1, 0]


@pytest.mark.skipif(not int8_kernels.u8s8_is_exact(), reason="this CPU has neither VNNI nor AMX: QGEMM's u8s8 "
                    "products saturate in int16 here, which is why auto routes only on AMX")
def test_convolutions_moved_to_qgemm_compute_the_same_outputs(tmp_path):
    rng = np.random.default_rng(0)
    path = int8_convs(tmp_path / "convs.onnx", rng)
    model = onnx.load(str(path))
    route_to_qgemm(model, min_depth=64)
    x = rng.normal(size=(2, 8, 12, 12)).astype(np.float32)
    np.testing.assert_allclose(run(model.SerializeToString(), x), run(str(path), x), atol=1e-5)

    everything = onnx.load(str(path))
    assert route_to_qgemm(everything, min_depth=0).routed == 2
    np.testing.assert_allclose(run(everything.SerializeToString(), x), run(str(path), x), atol=1e-5)


def test_weights_at_minus_128_stay_on_the_indirect_kernel(tmp_path):
    """q - 1 would saturate there, so the shift would change the convolution."""
    path = int8_convs(tmp_path / "convs.onnx", np.random.default_rng(1))
    model = onnx.load(str(path))
    for init in model.graph.initializer:
        array = numpy_helper.to_array(init)
        if init.data_type == TensorProto.INT8 and array.ndim == 4:
            array = array.copy()
            array.flat[0] = -128
            init.CopyFrom(numpy_helper.from_array(array, init.name))
    assert route_to_qgemm(model, min_depth=0) == int8_kernels.Routing(routed=0, kept=2)


def test_auto_picks_qgemm_only_where_the_cpu_has_amx_int8():
    assert resolve("auto", AMX_CPUINFO) == "gemm"
    assert resolve("auto", VNNI_CPUINFO) == "indirect"
    assert resolve("gemm", VNNI_CPUINFO) == "gemm" and resolve("indirect", AMX_CPUINFO) == "indirect"
    with pytest.raises(ValueError, match="int8_conv must be one of"):
        resolve("fast")


def test_gemm_asked_for_on_a_cpu_whose_qgemm_saturates_is_warned_about(caplog):
    avx512bw = "processor\t: 0\nflags\t\t: fpu sse avx2 avx512f avx512bw\n"
    assert int8_kernels.u8s8_is_exact(VNNI_CPUINFO) and int8_kernels.u8s8_is_exact(AMX_CPUINFO)
    assert not int8_kernels.u8s8_is_exact(avx512bw)
    assert resolve("gemm", avx512bw) == "gemm" and "may not compute what lm-export checked" in caplog.text
    caplog.clear()
    assert resolve("gemm", VNNI_CPUINFO) == "gemm" and caplog.text == ""


def test_session_source_is_the_file_itself_unless_something_moves(tmp_path):
    path = int8_convs(tmp_path / "convs.onnx", np.random.default_rng(2))
    assert session_source(path, "indirect", 0, "off") == (str(path), None)
    assert session_source(path, "gemm", 10_000, "off") == (str(path), int8_kernels.Routing(routed=0, kept=2))
    source, routing = session_source(path, "gemm", 0, "off")
    assert isinstance(source, bytes) and routing.routed == 2


def dequantized_weights(model):
    """Each convolution weight's float values, as its DequantizeLinear makes them."""
    initializers = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    weights = {}
    for node in model.graph.node:
        if node.op_type == "DequantizeLinear" and node.input[0] in initializers and initializers[node.input[0]].ndim == 4:
            q, scale, zero = (initializers[name] for name in node.input)
            weights[node.input[0]] = (q.astype(np.float64) - zero.reshape(-1, 1, 1, 1)) * scale.reshape(-1, 1, 1, 1)
    return weights


def test_only_a_convolution_with_an_offset_input_gets_uint8_weights_of_the_same_values(tmp_path):
    path = int8_convs(tmp_path / "convs.onnx", np.random.default_rng(3))
    before = onnx.load(str(path))
    model = onnx.load(str(path))
    # the first convolution reads x (zero-centred: uint8 zero point near 128), the second a Relu (zero point 0)
    assert route_offset_inputs_to_u8u8(model) == 1
    types = {name: array.dtype for name, array in
             ((i.name, numpy_helper.to_array(i)) for i in model.graph.initializer) if array.ndim == 4}
    assert sorted(types.values(), key=str) == [np.dtype(np.int8), np.dtype(np.uint8)]
    for name, values in dequantized_weights(before).items():
        np.testing.assert_array_equal(dequantized_weights(model)[name], values)
    assert route_offset_inputs_to_u8u8(model) == 0  # nothing left to move


def saturating_conv(path, rng):
    """One int8 convolution on a zero-centred input whose uint8 values and int8 weights are both large:
    on a CPU without VNNI, onnxruntime's uint8 x int8 pair sums pass int16's 32767 here."""
    w = numpy_helper.from_array(rng.uniform(0.5, 1.0, size=(16, 8, 3, 3)).astype(np.float32), "w")
    graph = helper.make_graph([helper.make_node("Conv", ["x", "w"], ["y"], pads=[1, 1, 1, 1])], "conv",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 8, 12, 12])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 16, 12, 12])], [w])
    return quantized(graph, path, rng, (1, 8, 12, 12), low=-1)


def test_the_guarded_graph_computes_its_qdq_arithmetic_where_the_int8_kernel_saturates(tmp_path):
    path = saturating_conv(tmp_path / "conv.onnx", np.random.default_rng(4))
    x = np.random.default_rng(5).uniform(0.6, 1.0, size=(1, 8, 12, 12)).astype(np.float32)  # uint8 values 204-255
    plain = ort.SessionOptions()
    plain.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL  # DQ -> float Conv -> Q
    reference = ort.InferenceSession(str(path), plain, providers=["CPUExecutionProvider"]).run(None, {"x": x})[0]
    source, routing = session_source(path, "indirect", 0, "on")
    assert isinstance(source, bytes) and routing == int8_kernels.Routing(routed=0, kept=0, exact=1)
    guarded, unguarded = run(source, x), run(str(path), x)
    step = np.abs(reference).max() / 255  # about one step of the output's uint8 grid
    assert np.abs(guarded - reference).max() <= 1.01 * step
    if not int8_kernels.u8s8_is_exact():  # this CPU's own kernel: the saturation the guard is for
        assert np.abs(unguarded - reference).max() > 4 * step


def test_the_saturation_guard_is_on_where_the_cpu_lacks_vnni_and_amx():
    avx2 = "processor\t: 0\nflags\t\t: fpu sse avx2 fma\n"
    assert guards_saturation("auto", avx2) and not guards_saturation("auto", VNNI_CPUINFO)
    assert not guards_saturation("auto", AMX_CPUINFO)
    assert guards_saturation("on", VNNI_CPUINFO) and not guards_saturation("off", avx2)
    with pytest.raises(ValueError, match="int8_saturation_guard must be one of auto, on, off"):
        guards_saturation("yes")
