"""The package as a library: declared ranges, the locked set CI installs, and the license it declares."""

from __future__ import annotations

import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
from lock_dependencies import closure  # noqa: E402

PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def locked() -> dict[str, str]:
    lines = (REPO / "constraints.txt").read_text().splitlines()
    pins = [line.split("==") for line in lines if line and not line.startswith("#")]
    return {canonicalize_name(name): version for name, version in pins}


LOCKED_EXTRAS = ("libero", "aloha", "bench", "test")  # what `.[test]` installs


def declared() -> list[Requirement]:
    extras = [r for extra in LOCKED_EXTRAS for r in PROJECT["optional-dependencies"][extra]]
    return [Requirement(r) for r in [*PROJECT["dependencies"], *extras] if not r.startswith(PROJECT["name"])]


def test_every_dependency_is_a_range_whose_lower_bound_is_the_locked_version():
    pins = locked()
    for requirement in declared():
        name = canonicalize_name(requirement.name)
        specs = {spec.operator: spec.version for spec in requirement.specifier}
        assert set(specs) == {">=", "<"}, f"{requirement}: expected a range '>=low,<high', found {specs}"
        assert name in pins, f"{name}: declared in pyproject.toml, missing from constraints.txt"
        assert specs[">="] == pins[name], f"{name}: lower bound {specs['>=']}, locked {pins[name]}"
        assert requirement.specifier.contains(pins[name]), f"{name}: locked {pins[name]} outside {requirement}"


def test_this_environment_is_the_locked_set():
    """What scripts/setup.sh installed is constraints.txt, neither more nor less of what the plugin pulls in."""
    assert closure(PROJECT["name"], {"test"}) == locked()
    assert metadata.version("lerobot") == locked()["lerobot"] == "0.6.1"


def test_the_license_file_is_the_declared_license():
    assert PROJECT["license"] == "Apache-2.0" and PROJECT["license-files"] == ["LICENSE"]
    text = (REPO / "LICENSE").read_text()
    assert text.split()[:4] == ["Apache", "License", "Version", "2.0,"]
    assert "END OF TERMS AND CONDITIONS" in text
    assert metadata.metadata(PROJECT["name"])["License-Expression"] == "Apache-2.0"
