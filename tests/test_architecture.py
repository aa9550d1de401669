"""The package's layers (docs/architecture.md): no import upward, no project import inside a
function outside cli/, and only the plant applies the actuators' forcing outside solver/."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ks_torchrl"

#: Layer of each top-level part of the package, lowest first (docs/architecture.md).
LAYERS = {"solver": 0, "plant": 1, "transforms": 2, "envs": 3, "agents": 4, "pipeline": 5, "analysis": 6,
          "cli": 7, "__init__": 7, "__main__": 7, "data": 0}


def _part(module: str) -> str:
    """``ks_torchrl.envs.make`` -> ``envs``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, source: str | None = None):
    """``(imported module, line, inside a function)`` for each project import of ``path``."""
    tree = ast.parse(path.read_text() if source is None else source)
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    functions = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    inside = {id(n) for f in functions for n in ast.walk(f) if n is not f}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [target] if node.module else [f"{target}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            if name == "ks_torchrl" or name.startswith("ks_torchrl."):
                yield name, node.lineno, id(node) in inside


def _files():
    return sorted(p for p in PACKAGE.rglob("*.py"))


def test_every_part_has_a_layer():
    parts = {(_module_name(p).split(".") + ["__init__"])[1] for p in _files()}
    assert parts <= set(LAYERS), parts - set(LAYERS)


@pytest.mark.parametrize("path", _files(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_import_upward_and_none_inside_functions(path):
    own = _part(_module_name(path)) if path.name != "__init__.py" or path.parent != PACKAGE else "__init__"
    for name, line, in_function in _imports(path):
        if name == "ks_torchrl":
            continue
        assert LAYERS[_part(name)] <= LAYERS[own], f"{path.name}:{line} imports {name} from a higher layer"
        assert not in_function or own == "cli", f"{path.name}:{line} imports {name} inside a function"


def test_the_checker_sees_upward_and_function_imports():
    # the checks above can fail: a module of the plant layer that imports the pipeline inside a function
    probe = PACKAGE / "plant" / "probe.py"
    found = list(_imports(probe, "import torch\n\ndef f():\n    from ..pipeline import train\n"))
    assert found == [("ks_torchrl.pipeline", 4, True)]
    assert LAYERS[_part(found[0][0])] > LAYERS[_part(_module_name(probe))]
    assert list(_imports(probe, "from .. import envs\n")) == [("ks_torchrl.envs", 1, False)]


def test_only_the_plant_applies_the_actuators_forcing():
    users = []
    for path in _files():
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] == "solver":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr == "forcing":
                users.append(str(rel))
    assert sorted(set(users)) == ["plant/plant.py"], users
