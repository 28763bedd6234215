"""The authors' code for the parity tests, read from a checkout named by VLACT_STARVLA_SRC.

VLACT_STARVLA_SRC is the folder holding their `starVLA/` package (github.com/starVLA/VLAct).
Nothing of theirs is kept in this repository: every test that needs it is skipped, with the
reason, when the variable is unset or when their code does not import with our packages.

Their framework files (`QwenPI_v4.py`, `QwenHybrid_xrobot_padding.py`) import the VLM stack at the
top (`base_framework`, `get_vlm_model` and its `qwen_vl_utils`, `trainer_utils`, `deployment.*`),
none of which the heads' arithmetic uses, and most of which our environment lacks. So
`definitions` executes, in file order, only the file's imports of outside packages
(`OUTSIDE`), the module-level definitions asked for and, for a "Class.method" name, that method
in a plain class of the same name; what their `starVLA` imports would have supplied is passed
in `provided`. `module` imports a whole file by path (their `flow_matching_loss.py` needs only
torch).
"""

from __future__ import annotations

import ast
import importlib.util
import os
from pathlib import Path
from types import ModuleType, SimpleNamespace

import pytest

ENV = "VLACT_STARVLA_SRC"
OUTSIDE = {"math", "typing", "dataclasses", "numpy", "torch", "transformers"}  # imports executed as written
LOSS = "starVLA/model/modules/action_model/flow_matching_loss.py"
PI_V4 = "starVLA/model/framework/QwenPI_v4.py"
HYBRID = "starVLA/model/framework/QwenHybrid_xrobot_padding.py"
GR00T = "starVLA.model.modules.action_model.GR00T_ActionHeader"


def root() -> Path:
    """The checkout's folder; skips the test when VLACT_STARVLA_SRC is unset."""
    value = os.environ.get(ENV)
    if not value:
        pytest.skip(f"{ENV} unset: set it to the folder holding the authors' starVLA/ package (starVLA/VLAct)")
    folder = Path(value)
    if not (folder / "starVLA").is_dir():
        pytest.fail(f"{ENV}: expected a folder holding starVLA/ (a checkout of starVLA/VLAct), found {folder}")
    return folder


def _path(relative: str) -> Path:
    path = root() / relative
    if not path.is_file():
        pytest.skip(f"{relative}: not in {root()}")
    return path


def module(relative: str) -> ModuleType:
    """Their file imported by path as a module of its own; skips the test if its imports fail."""
    path = _path(relative)
    spec = importlib.util.spec_from_file_location(f"starvla_parity_{path.stem}", path)
    loaded = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(loaded)
    except ImportError as error:
        pytest.skip(f"{relative} does not import with this environment: {type(error).__name__}: {error}")
    return loaded


def _outside_import(node: ast.stmt) -> bool:
    if isinstance(node, ast.Import):
        return all(alias.name.split(".")[0] in OUTSIDE for alias in node.names)
    return isinstance(node, ast.ImportFrom) and node.level == 0 and node.module.split(".")[0] in OUTSIDE


def _defined(node: ast.stmt) -> list[str]:
    if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
        return [node.name]
    if isinstance(node, ast.Assign):
        return [t.id for t in node.targets if isinstance(t, ast.Name)]
    return []


def definitions(relative: str, names: list[str], provided: dict | None = None) -> SimpleNamespace:
    """The named definitions of their file: "name" (a function, class or constant) or
    "Class.method" (gathered into a plain class `Class` without the file's base class). A name the
    file does not define fails the test: their code changed."""
    path = _path(relative)
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    namespace = {**(provided or {}), "__name__": f"starvla_parity_{path.stem}"}
    wanted = {name for name in names if "." not in name}
    methods: dict[str, list[str]] = {}
    for name in names:
        if "." in name:
            owner, method = name.split(".")
            methods.setdefault(owner, []).append(method)

    def run(nodes: list[ast.stmt]) -> None:
        exec(compile(ast.Module(body=nodes, type_ignores=[]), str(path), "exec"), namespace)

    found = {}
    for node in tree.body:
        if _outside_import(node):
            try:
                run([node])
            except ImportError as error:
                pytest.skip(f"{relative} does not import with this environment: {type(error).__name__}: {error}")
        elif wanted & set(_defined(node)):
            run([node])
        elif isinstance(node, ast.ClassDef) and node.name in methods:
            bodies = {n.name: n for n in node.body if isinstance(n, ast.FunctionDef)}
            missing = [m for m in methods[node.name] if m not in bodies]
            if missing:
                pytest.fail(f"{relative}: class {node.name} has no {missing}")
            local: dict = {}
            exec(compile(ast.Module(body=[bodies[m] for m in methods[node.name]], type_ignores=[]), str(path),
                         "exec"), namespace, local)
            found[node.name] = type(node.name, (), local)
    missing = sorted((wanted - set(namespace)) | (set(methods) - set(found)))
    if missing:
        pytest.fail(f"{relative}: defines no {missing}")
    return SimpleNamespace(**{name: namespace[name] for name in wanted}, **found)
