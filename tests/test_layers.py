"""The package's layers import downward only (DESIGN.md section 2).

Two checks: import-linter's layers contract in ``pyproject.toml`` over every import of the
package (also those inside functions), and each layer imported alone in a fresh interpreter,
after which no module of a layer above it may be loaded.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def contract_layers() -> list[list[str]]:
    """The layers of the contract, top first, each a list of its sibling modules."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = [c for c in cfg["contracts"] if c["type"] == "layers"]
    return [[m.strip() for m in layer.split("|")] for layer in contract["layers"]]


def test_the_import_linter_contract_is_kept():
    lint = pytest.importorskip("importlinter.cli")
    code = lint.lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True)
    assert code == lint.EXIT_STATUS_SUCCESS, "a module imports a layer above its own: run lint-imports for the chain"


def test_the_contract_names_every_subpackage_and_module_of_the_package():
    named = {m for layer in contract_layers() for m in layer}
    present = {p.stem if p.is_file() else p.name for p in (ROOT / "hmars_rl").iterdir()
               if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and (p / "__init__.py").is_file())}
    assert present - named == set(), f"modules outside every layer: {sorted(present - named)}"
    assert named - present == set(), f"layers naming no module: {sorted(named - present)}"


@pytest.mark.parametrize("depth", range(len(contract_layers())))
def test_a_layer_imported_alone_loads_no_module_of_a_layer_above(depth):
    layers = contract_layers()
    above = [m for layer in layers[:depth] for m in layer]
    code = (
        "import importlib, json, pkgutil, sys\n"
        f"for name in {layers[depth]!r}:\n"
        "    mod = importlib.import_module('hmars_rl.' + name)\n"
        "    for info in pkgutil.walk_packages(getattr(mod, '__path__', []), mod.__name__ + '.'):\n"
        "        if not info.name.endswith('__main__'):\n"
        "            importlib.import_module(info.name)\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    upper = [m for m in loaded if any(m == f"hmars_rl.{a}" or m.startswith(f"hmars_rl.{a}.") for a in above)]
    assert upper == [], f"importing {layers[depth]} loaded modules of layers above it: {upper}"
