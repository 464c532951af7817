"""Each distinct graph exported once: ``torch.onnx.export`` memoised on disk by what the graph is made of.

The suite exports the same tiny models again and again (every int8 test of lm-export re-exports the
same checkpoint's fp32 graphs first; the Grounded SAM2 fixtures export the detector the detector
tests export), and one dynamo export costs 3-80 s on two cores whatever the model's size. Identical
inputs give the identical graph, so the first export of a graph is real and the others copy its
file. The key is everything the exporter reads: the module's classes, their forward code,
hyperparameters, attributes, weights and buffers, the example (float tensors by shape and dtype:
the callers draw them at random and the tracer reads only their shapes), the module's outputs on
seeded stand-ins of it, the export options, the exporter's and the models' code (``export/``,
``policy/``) and the tools' versions. Anything the key cannot describe (a module that raises on its
example, an attribute of no known kind) goes to the exporter.

Files live in pytest's cache directory (a temporary one without it), one folder per code digest,
written atomically under a lock so that xdist workers share them; ``--graph-cache=off`` exports
every time.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import functools
import hashlib
import json
import os
import shutil
import tempfile
import types
from pathlib import Path

from tests.cached import ROOT, locked, sources_digest

MODES = ("disk", "off")


class Unkeyable(Exception):
    """Something the export depends on that the key cannot describe: export for real."""


def code_digest() -> str:
    """The code an exported graph depends on: the graph wrappers and models, and the tools' versions."""
    files = [*ROOT.glob("export/*.py"), *ROOT.glob("policy/*.py"), Path(__file__)]
    return sources_digest(files, ("torch", "onnx", "onnxscript", "onnx_ir", "transformers"))


def _update(digest, value, depth: int = 0, visiting: frozenset = frozenset()) -> None:
    """Feed ``value`` into ``digest`` by content; raise Unkeyable for what has no stable content.
    ``visiting``: the functions on the way here (a closure may hold its own function)."""
    import numpy as np
    import torch

    if depth > 32:
        raise Unkeyable("nested too deep")
    if value is None or value is Ellipsis or isinstance(value, (bool, int, float, complex, str, bytes, torch.dtype,
                                                                torch.device, torch.Size, enum.Enum)):
        digest.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, torch.Tensor):
        tensor = value.detach().cpu().contiguous()
        digest.update(f"tensor:{tensor.dtype}:{tuple(tensor.shape)};".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    elif isinstance(value, np.ndarray):
        digest.update(f"array:{value.dtype}:{value.shape};".encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, (tuple, list)):
        digest.update(f"{type(value).__name__}[{len(value)}];".encode())
        for item in value:
            _update(digest, item, depth + 1, visiting)
    elif isinstance(value, dict):
        digest.update(f"dict[{len(value)}];".encode())
        for key in sorted(value, key=repr):
            _update(digest, key, depth + 1, visiting)
            _update(digest, value[key], depth + 1, visiting)
    elif isinstance(value, (set, frozenset)):
        _update(digest, sorted(value, key=repr), depth + 1, visiting)
    elif type(value).__name__.endswith("Config") and hasattr(value, "to_dict"):  # transformers' configs
        _update(digest, _graph_fields(value.to_dict()), depth + 1, visiting)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        digest.update(f"dataclass:{type(value).__qualname__};".encode())
        _update(digest, {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}, depth + 1, visiting)
    elif isinstance(value, functools.partial):
        _update(digest, (value.func, value.args, value.keywords), depth + 1, visiting)
    elif isinstance(value, types.FunctionType):  # a function or lambda set on an instance, or a forward
        digest.update(f"function:{value.__module__}.{value.__qualname__};".encode())
        if id(value) in visiting:
            return
        _update(digest, value.__code__, depth + 1, visiting)
        cells = [cell.cell_contents for cell in value.__closure__ or ()]
        _update(digest, cells, depth + 1, visiting | {id(value)})
    elif isinstance(value, types.CodeType):  # its constants may hold code objects, whose repr has an address
        digest.update(f"code:{value.co_name}:{value.co_names};".encode())
        digest.update(value.co_code)
        _update(digest, value.co_consts, depth + 1, visiting)
    elif isinstance(value, types.MethodType):  # a bound method: its function
        _update(digest, value.__func__, depth + 1, visiting)
    elif isinstance(value, (types.BuiltinFunctionType, type)):
        digest.update(f"{type(value).__name__}:{value.__module__}.{value.__qualname__};".encode())
    elif type(value).__name__ == "Dim" or type(value).__module__.startswith("torch.export"):
        digest.update(f"{value!r};".encode())
    else:
        raise Unkeyable(f"cannot key a {type(value).__qualname__}")


# What a Hugging Face model carries that its graph does not depend on: where it was loaded from, the
# version and class names saving wrote (the classes themselves are in the key), its dtype (the
# parameters' dtypes are), what loading did (hub kernels, had any been swapped in, would show as
# other modules and outputs). Without them a model built in memory and the same model loaded from a
# directory export once.
_PROVENANCE = {"_name_or_path", "name_or_path", "transformers_version", "_commit_hash", "architectures", "dtype",
               "torch_dtype", "_weight_conversions", "_use_kernels", "_kernels_mode"}


def _graph_fields(config: dict) -> dict:
    return {k: _graph_fields(v) if isinstance(v, dict) else v for k, v in config.items() if k not in _PROVENANCE}


_TORCH_INTERNALS = {"_parameters", "_buffers", "_modules", "_non_persistent_buffers_set", "_backward_pre_hooks",
                    "_backward_hooks", "_is_full_backward_hook", "_forward_hooks", "_forward_hooks_with_kwargs",
                    "_forward_hooks_always_called", "_forward_pre_hooks", "_forward_pre_hooks_with_kwargs",
                    "_state_dict_hooks", "_state_dict_pre_hooks", "_load_state_dict_pre_hooks",
                    "_load_state_dict_post_hooks"}


def _hooks(module) -> list:
    """A module's forward hooks in order, with how each is called (their ids count up per process)."""
    flags = (module._forward_pre_hooks_with_kwargs, module._forward_hooks_with_kwargs,
             module._forward_hooks_always_called)
    return [(kind, hook, [hook_id in flag for flag in flags])
            for kind, hooks in (("pre", module._forward_pre_hooks), ("post", module._forward_hooks))
            for hook_id, hook in hooks.items()]


def export_parts(module, args, kwargs) -> dict[str, str]:
    """What an export of ``module`` on ``args`` with ``kwargs`` is made of, a digest per part (each
    submodule, the example, the options, the outputs): ``export_key`` combines them, and
    $LASTMETER_GRAPH_CACHE_LOG lists them, to find what made two exports of one graph differ."""
    import torch

    def digest_of(*values) -> str:
        digest = hashlib.sha256()
        for value in values:
            _update(digest, value)
        return digest.hexdigest()[:16]

    parts = {}
    for name, sub in module.named_modules(remove_duplicate=False):
        attributes = {k: v for k, v in vars(sub).items() if k not in _TORCH_INTERNALS and k not in _PROVENANCE}
        parts[f"module {name or '.'}"] = digest_of(
            f"{type(sub).__module__}.{type(sub).__qualname__}:{sub.extra_repr()}",
            type(sub).forward,  # a test may patch a class's forward
            attributes, dict(sub.named_parameters(recurse=False)), dict(sub.named_buffers(recurse=False)),
            _hooks(sub))
    args = args if isinstance(args, tuple) else (args,)
    # Float examples are drawn at random by the exporter's callers (the tracer reads only their
    # shapes): keyed by shape, and the outputs below taken on seeded stand-ins of those shapes.
    generator = torch.Generator().manual_seed(0)
    floats = [isinstance(a, torch.Tensor) and a.is_floating_point() for a in args]
    parts["example"] = digest_of([("float", a.dtype, tuple(a.shape)) if f else a for a, f in zip(args, floats)])
    parts["options"] = digest_of(kwargs)
    stand_ins = tuple(torch.rand(a.shape, generator=generator, dtype=a.dtype) if f else a for a, f in zip(args, floats))
    try:  # on a copy: a forward may fill a module's caches, which the export would then see
        with torch.no_grad():
            outputs = copy.deepcopy(module)(*stand_ins)
    except Exception as exc:  # the exporter reports it as it would
        raise Unkeyable(f"the module raised {type(exc).__name__} on its example") from None
    parts["outputs"] = digest_of(outputs)
    return parts


def export_key(parts: dict[str, str]) -> str:
    return hashlib.sha256(repr(sorted(parts.items())).encode()).hexdigest()[:24]


class CachedProgram:
    """Stands for the ONNXProgram of an earlier identical export: ``save`` writes its file."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def save(self, destination, *, external_data: bool = False, **options) -> None:
        if external_data or options:
            raise NotImplementedError("tests/graph_cache.py stores self-contained graphs: extend it for "
                                      f"save(external_data={external_data}, {options})")
        shutil.copyfile(self.path, destination)

    def __getattr__(self, name):
        raise AttributeError(f"a graph from tests/graph_cache.py has only save(); {name} was asked for: "
                             "extend the cache or run with --graph-cache=off")


class GraphCache:
    """The wrapper around ``torch.onnx.export``, with its folder and what it has done this session."""

    def __init__(self, folder: Path, export) -> None:
        self.folder = folder
        self.export = export
        self.hits = self.misses = 0
        self.unkeyed: list[str] = []  # why each export the key could not describe went to the exporter

    def __call__(self, module, args=(), *rest, **kwargs):
        if rest or kwargs.get("dynamo") is not True or "f" in kwargs:
            return self.export(module, args, *rest, **kwargs)  # not the call export_graph makes
        try:
            parts = export_parts(module, args, kwargs)
        except Exception as why:  # Unkeyable, or the key's own bug: never the export's failure
            self.unkeyed.append(f"{type(module).__name__}: {type(why).__name__}: {why}")
            return self.export(module, args, **kwargs)
        key = export_key(parts)
        if os.environ.get("LASTMETER_GRAPH_CACHE_LOG"):
            with open(os.environ["LASTMETER_GRAPH_CACHE_LOG"], "a") as log:
                log.write(json.dumps({"graph": type(module).__name__, "key": key, "parts": parts}) + "\n")
        path = self.folder / f"{key}.onnx"
        with locked(self.folder / f"{key}.lock"):
            if path.is_file():
                self.hits += 1
                return CachedProgram(path)
            self.misses += 1
            program = self.export(module, args, **kwargs)
            handle, temporary = tempfile.mkstemp(dir=self.folder, suffix=".part")
            os.close(handle)
            program.save(temporary, external_data=False)
            os.replace(temporary, path)
            return program


def prune(folder: Path) -> Path:
    """The folder of this code's graphs, made if missing; other code digests' folders removed."""
    current = folder / code_digest()
    current.mkdir(parents=True, exist_ok=True)
    for other in folder.iterdir():
        if other.is_dir() and other != current:
            shutil.rmtree(other, ignore_errors=True)
    return current


def install(folder: Path) -> GraphCache:
    """Wrap ``torch.onnx.export`` in this process, keeping graphs in ``folder`` (made by ``prune``)."""
    import torch.onnx

    cache = GraphCache(folder, torch.onnx.export)
    torch.onnx.export = cache
    return cache
