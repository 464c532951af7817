"""A bundle's weights stored once: every graph's large tensors in one ``weights.bin``.

A bundle's graphs share most of their weights: the head's are in ``head.onnx``, ``step.onnx``
and ``goal.onnx``; an int8 bundle also has its fp32 encoder in both ``encoder.fp32.onnx`` and
``step.fp32.onnx``. Written inline, a ResNet18-uni int8 bundle at 224x224 took 235 MB on disk
for 91 MB of distinct tensors, and ``verify_bundle`` hashed all of it at every start. Here each
graph keeps its nodes and small tensors, and every initializer of at least ``MIN_BYTES`` points
into ``weights.bin`` (ONNX external data: location, offset, length), each distinct tensor written
once. onnxruntime and ``onnx.load`` read it from beside the graph, so a bundle steps exactly as
it did inline; the manifest records the file's sha256 and the runtime checks it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import onnx
from onnx import numpy_helper

from runtime.manifest import WEIGHTS_FILE

MIN_BYTES = 1024
"""Smaller tensors (shapes, scales, zero points) stay in their graph."""

ALIGN = 4096
"""Each tensor starts on a page, so that onnxruntime can map it instead of copying it."""

_DATA_FIELDS = ("raw_data", "float_data", "int32_data", "int64_data", "double_data", "uint64_data")


@dataclass(frozen=True)
class StoredWeights:
    """What ``store_weights_once`` wrote: the file, and the bytes before and after sharing."""

    file: Path
    sha256: str  # of ``file``, hashed as it was written
    bytes: int  # ``file``'s size, alignment padding included
    inline_bytes: int  # the large tensors' bytes summed over every graph, as they were inline
    stored_bytes: int  # the distinct tensors' bytes in ``file``, alignment padding excluded
    tensors: int
    distinct: int

    def to_dict(self) -> dict[str, object]:
        return {"file": self.file.name, "sha256": self.sha256, "bytes": self.bytes,
                "inline_bytes": self.inline_bytes, "tensors": self.tensors, "distinct": self.distinct}


def _tensor_bytes(tensor: onnx.TensorProto) -> bytes:
    if tensor.HasField("raw_data"):
        return tensor.raw_data  # little-endian, as ONNX stores it
    array = numpy_helper.to_array(tensor)
    return array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()


def _point_at(tensor: onnx.TensorProto, offset: int, length: int) -> None:
    """Make ``tensor`` read its data from ``weights.bin`` (ONNX's external-data keys)."""
    for field in _DATA_FIELDS:
        tensor.ClearField(field)
    del tensor.external_data[:]
    for key, value in (("location", WEIGHTS_FILE), ("offset", str(offset)), ("length", str(length))):
        entry = tensor.external_data.add()
        entry.key, entry.value = key, value
    tensor.data_location = onnx.TensorProto.EXTERNAL


#: Node metadata the exporter fills with the Python call stack, absolute paths of the machine that
#: exported included: dropped, so that a graph is the same bytes wherever it was exported.
SOURCE_PATH_KEYS = frozenset({"pkg.torch.onnx.stack_trace"})


def drop_source_paths(model: onnx.ModelProto) -> None:
    """Remove ``SOURCE_PATH_KEYS`` from every node of ``model`` (its functions' nodes too)."""
    for nodes in [model.graph.node, *(function.node for function in model.functions)]:
        for node in nodes:
            kept = [prop for prop in node.metadata_props if prop.key not in SOURCE_PATH_KEYS]
            if len(kept) != len(node.metadata_props):
                del node.metadata_props[:]
                node.metadata_props.extend(kept)


def store_weights_once(graphs: dict[str, Path]) -> StoredWeights:
    """Move the large initializers of ``graphs`` (inline ONNX files, all in one directory) into
    that directory's ``weights.bin``, one copy of each distinct tensor, and rewrite each graph to
    point there. Tensor contents, names and order are unchanged."""
    folders = {path.parent for path in graphs.values()}
    if len(folders) != 1:
        raise ValueError(f"a bundle's graphs lie in one directory, not {sorted(map(str, folders))}")
    weights = folders.pop() / WEIGHTS_FILE
    where: dict[bytes, tuple[int, int]] = {}  # content digest -> (offset, length)
    inline = tensors = 0
    digest = hashlib.sha256()  # of the file as written, so that it is not read back to be hashed
    with open(weights, "wb") as out:
        for path in graphs.values():
            model = onnx.load(str(path))
            drop_source_paths(model)
            for tensor in model.graph.initializer:
                if tensor.data_type == onnx.TensorProto.STRING:
                    continue
                data = _tensor_bytes(tensor)
                if len(data) < MIN_BYTES:
                    continue
                key = hashlib.sha256(data).digest()  # shape and type stay in the graph: equal bytes are shared
                if key not in where:
                    padding = bytes(-out.tell() % ALIGN)
                    for chunk in (padding, data):
                        out.write(chunk)
                        digest.update(chunk)
                    where[key] = (out.tell() - len(data), len(data))
                _point_at(tensor, *where[key])
                inline += len(data)
                tensors += 1
            path.write_bytes(model.SerializeToString())
        size = out.tell()
    return StoredWeights(weights, digest.hexdigest(), size, inline, sum(length for _, length in where.values()),
                         tensors, len(where))
