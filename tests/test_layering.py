"""The import rules of the layout, checked from the source (AST: nothing is imported to check them).

Packages form layers; each may import only the layers below it:

    configs                    YAML defaults, the loader, UserError
    drivers                    the RobotDriver interface, Spot, Zenoh, the mock's launcher
    runtime                    the robot side: bundle, sessions, loop, safety, lm-run
    sim                        the simulation: lm-mock-robot, worlds, expert, lm-collect, lm-eval
    policy                     PyTorch models, checkpoints, the training loop
    export                     torch -> ONNX bundles, lm-export
    training                   lm-train (the training loop with lm-export's int8 encoder)
    bench                      benchmarks and lm-bench (anything)

The robot side (configs, drivers, runtime) and the simulation never import torch, torchvision or
transformers; no module imports another module's private name; no import cycle between modules.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
ALLOWED = {
    "configs": set(),
    "drivers": {"configs"},
    "runtime": {"configs", "drivers"},
    "sim": {"configs", "drivers", "runtime"},
    "policy": {"configs", "drivers", "runtime"},
    "export": {"configs", "drivers", "runtime", "policy"},
    "training": {"configs", "drivers", "runtime", "sim", "policy", "export"},
    "bench": {"configs", "drivers", "runtime", "sim", "policy", "export", "training", "tests"},
}
TORCH = {"torch", "torchvision", "transformers"}
TORCH_FREE = ("configs", "drivers", "runtime", "sim")


def module_name(path: pathlib.Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def project_modules() -> dict[str, pathlib.Path]:
    return {module_name(path): path for package in ALLOWED for path in sorted((ROOT / package).rglob("*.py"))}


MODULES = project_modules()


def imports(path: pathlib.Path) -> list[tuple[str, str | None, int]]:
    """(module, name or None, line) of every absolute import, at module level or inside functions."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(alias.name, None, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found += [(node.module, alias.name, node.lineno) for alias in node.names]
    return found


def resolve(module: str, name: str | None) -> str | None:
    """The project module an import names (``from pkg import mod`` is the module ``pkg.mod``)."""
    if name and f"{module}.{name}" in MODULES:
        return f"{module}.{name}"
    return module if module in MODULES else None


def test_every_package_imports_only_the_layers_below_it():
    offenders = []
    for name, path in MODULES.items():
        package = name.split(".")[0]
        for module, _, line in imports(path):
            target = module.split(".")[0]
            if target in ALLOWED or target == "tests":
                if target != package and target not in ALLOWED[package]:
                    offenders.append(f"{path.relative_to(ROOT)}:{line} imports {module} ({package} may not import {target})")
    assert offenders == []


def test_policy_never_imports_the_exporter():
    assert "export" not in ALLOWED["policy"]
    offenders = [f"{module_name(p)} -> {m}" for n, p in MODULES.items() if n.startswith("policy")
                 for m, _, _ in imports(p) if m.split(".")[0] == "export"]
    assert offenders == []


@pytest.mark.parametrize("package", TORCH_FREE)
def test_the_robot_side_and_the_simulation_never_import_torch(package):
    offenders = [f"{path.relative_to(ROOT)}:{line}: {module}" for name, path in MODULES.items()
                 if name.split(".")[0] == package for module, _, line in imports(path) if module.split(".")[0] in TORCH]
    assert offenders == []


def test_no_module_imports_another_modules_private_name():
    offenders = []
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text())
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:
                    target = resolve(node.module, alias.name)
                    if alias.name.startswith("_") and target and target != name:
                        offenders.append(f"{name}:{node.lineno} imports {node.module}.{alias.name}")
                    if target == f"{node.module}.{alias.name}":
                        aliases[alias.asname or alias.name] = target
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name in MODULES and alias.asname:
                        aliases[alias.asname] = alias.name
        for node in ast.walk(tree):  # module._private through an imported module
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                offenders.append(f"{name}:{node.lineno} uses {aliases[node.value.id]}.{node.attr}")
    assert offenders == []


def test_no_import_cycles_between_modules():
    graph = {name: {t for m, n, _ in imports(path) if (t := resolve(m, n)) and t != name} for name, path in MODULES.items()}
    # A package's __init__ is imported with each of its modules; a module importing its own
    # package's __init__ is how Python works, not a cycle of ours.
    graph = {name: {t for t in targets if not name.startswith(t + ".")} for name, targets in graph.items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for target in sorted(graph.get(node, ())):
            if state.get(target) == 1:
                cycles.append(trail[trail.index(target):] + [target] if target in trail else [node, target])
            elif target not in state:
                visit(target, trail + [target])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert cycles == []


def test_the_rules_cover_every_package_that_ships():
    import tomllib

    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    assert {pattern.rstrip("*") for pattern in include} == set(ALLOWED)
