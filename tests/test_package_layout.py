"""The package's shape (docs/design.md): the two data subsystems apart, the policy free of the offline
tools, arrows downwards only, small files."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "lerobot_vlact"


def imported_modules(path: Path) -> set[str]:
    """Absolute names of the lerobot_vlact modules one file imports (relative imports resolved)."""
    module = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
            name = ".".join([*base, node.module] if node.module else base)
            found.add(name)
    return {name for name in found if name.startswith("lerobot_vlact")}


def files_under(folder: str) -> list[Path]:
    return sorted((PACKAGE / folder).rglob("*.py"))


def loaded_modules(module: str) -> list[str]:
    """The lerobot_vlact and datatrove modules a fresh interpreter holds after importing `module`."""
    code = (f"import json, sys, {module}; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('lerobot_vlact', 'datatrove')))))")
    return json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                     timeout=300).stdout.splitlines()[-1])


def test_importing_the_plugin_loads_no_offline_tool():
    loaded = loaded_modules("lerobot_policy_vlact")  # what LeRobot's plugin discovery imports
    assert "lerobot_vlact.policies.vlact.modeling_vlact" in loaded  # the check sees what the import loads
    offline = [m for m in loaded if m.startswith(("lerobot_vlact.demo", "lerobot_vlact.tools", "lerobot_vlact.testing",
                                                  "lerobot_vlact.study", "datatrove", "submitit"))
               or (m.startswith("lerobot_vlact.data.mixture.") and m != "lerobot_vlact.data.mixture.format")]
    assert offline == []


def test_the_mixture_builder_loads_no_policy_and_the_package_names_it_on_first_use():
    assert not [m for m in loaded_modules("lerobot_vlact.data.mixture.cli") if m.startswith("lerobot_vlact.policies")]
    import lerobot_vlact
    from lerobot_vlact.policies.vlact import VLActPolicy

    assert lerobot_vlact.VLActPolicy is VLActPolicy
    with pytest.raises(AttributeError, match="module 'lerobot_vlact' has no attribute 'VLActPolcy'"):
        lerobot_vlact.VLActPolcy


def test_the_mixture_builder_and_the_caption_stream_do_not_import_each_other():
    for own, other in (("mixture", "captions"), ("captions", "mixture")):
        for path in files_under(f"data/{own}"):
            crossing = {m for m in imported_modules(path) if m.startswith(f"lerobot_vlact.data.{other}")}
            assert crossing == set(), f"{path.relative_to(PACKAGE)} imports {crossing}"


def test_embodiments_import_nothing_above_them():
    for path in files_under("embodiments"):
        above = {m for m in imported_modules(path) if not m.startswith("lerobot_vlact.embodiments")}
        assert above == set(), f"{path.relative_to(PACKAGE)} imports {above}"


def test_no_package_file_is_over_400_lines():
    long = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py") if (n := len(p.read_text().splitlines())) > 400}
    assert long == {}


def test_the_import_reader_resolves_relative_imports():
    """The reader the checks above rely on, on a file whose imports are known."""
    names = imported_modules(PACKAGE / "data" / "mixture" / "plan.py")
    assert {"lerobot_vlact.data.mixture.cleaning", "lerobot_vlact.data.mixture.format"} <= names
