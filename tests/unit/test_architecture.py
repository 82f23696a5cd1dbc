"""The layering is a checked contract: import-linter's contracts in pyproject.toml must all hold,
and every folder of the three packages must have its place in them."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _contracts() -> list[dict]:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]


def _lint_imports() -> list[str]:
    exe = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))
    if not Path(exe).exists():
        pytest.skip("import-linter is not installed (pip install '.[test]')")
    return [exe]


@pytest.mark.slow  # lint-imports runs as a subprocess
def test_every_import_contract_is_kept():
    done = subprocess.run(_lint_imports(), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert f"Contracts: {len(_contracts())} kept, 0 broken." in done.stdout


def _layer_modules(contract: dict) -> set[str]:
    return {name.strip() for layer in contract["layers"] for name in layer.replace(":", "|").split("|")}


def test_every_folder_has_a_layer():
    layers = _contracts()[0]
    assert layers["type"] == "layers"
    placed = _layer_modules(layers)
    for package in ("swarm",):
        for folder in sorted((REPO / package).iterdir()):
            if (folder / "__init__.py").exists():
                assert f"{package}.{folder.name}" in placed, f"{package}/{folder.name} is in no layer of {layers['name']!r}"
    assert {"world", "agents"} <= placed
    agents = next(c for c in _contracts() if c["name"].startswith("Agents"))
    for folder in sorted((REPO / "agents").iterdir()):
        if (folder / "__init__.py").exists():
            assert f"agents.{folder.name}" in _layer_modules(agents), f"agents/{folder.name} is in no layer"


def test_pure_cores_are_named_in_the_purity_contract():
    pure = next(c for c in _contracts() if c["name"].startswith("Pure cores"))
    for module in ("swarm.core", "agents.control", "agents.planning", "world.arbiter", "swarm.services.verdict"):
        assert module in pure["source_modules"]
    assert {"zenoh", "pybullet", "rerun", "msgpack"} <= set(pure["forbidden_modules"])
