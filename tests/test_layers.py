"""The layers of docs/architecture.md: imports run one way, and the light commands stay light."""

from __future__ import annotations

import ast
import subprocess
import sys

from tests.conftest import ROOT

# core <- behaviors, models, sim, ur (adapters: none imports another) <- cell (the application shell)
LAYER = {"core": 0, "behaviors": 1, "models": 1, "sim": 1, "ur": 1, "cell": 2}
VENDOR = {"torch": "torch", "torchvision": "torch", "py_trees": "py_trees", "sapien": "sapien",
          "rtde_control": "ur_rtde", "rtde_receive": "ur_rtde", "rtde_io": "ur_rtde"}
ALLOWED_VENDORS = {
    "core": set(),
    "behaviors": {"py_trees"},
    "models": {"torch"},
    "sim": {"sapien"},
    "ur": {"ur_rtde"},
    "cell": {"py_trees", "torch"},  # the shell may load what it runs (lazily); it never drives a simulator or arm itself
}


def imported_modules(source: str) -> set[str]:
    """Every module a source imports, at the top or inside a function (lazy imports count too)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def violations(sources: dict[str, str]) -> list[str]:
    """`package/module.py` -> source; one line per import that breaks the layering."""
    found = []
    for path, source in sorted(sources.items()):
        package = path.split("/")[0]
        for module in sorted(imported_modules(source)):
            top = module.split(".")[0]
            if top == "tests":
                found.append(f"{path}: production code imports test code ({module})")
            elif top in LAYER and top != package:
                if LAYER[top] >= LAYER[package]:
                    found.append(f"{path}: {package} (layer {LAYER[package]}) imports {module} (layer {LAYER[top]})")
            elif top in VENDOR and VENDOR[top] not in ALLOWED_VENDORS[package]:
                found.append(f"{path}: {package} imports {VENDOR[top]} ({module})")
    return found


def production_sources() -> dict[str, str]:
    return {
        str(path.relative_to(ROOT)): path.read_text(encoding="utf-8")
        for package in LAYER for path in (ROOT / package).rglob("*.py")
    }


def test_imports_run_one_way() -> None:
    sources = production_sources()
    assert len(sources) > 40 and all(package in {p.split("/")[0] for p in sources} for package in LAYER)
    assert violations(sources) == []


def test_a_back_edge_or_a_vendor_sdk_in_the_wrong_layer_is_caught() -> None:
    sources = production_sources()
    sources["core/geometry.py"] += "\nfrom behaviors import keys\n"
    sources["behaviors/servo.py"] += "\ndef f():\n    import torch\n"
    sources["sim/backend.py"] += "\nimport ur.arm\n"
    sources["ur/arm.py"] += "\nfrom tests.loopback import constants\n"
    assert violations(sources) == [
        "behaviors/servo.py: behaviors imports torch (torch)",
        "core/geometry.py: core (layer 0) imports behaviors (layer 1)",
        "sim/backend.py: sim (layer 1) imports ur.arm (layer 1)",
        "ur/arm.py: production code imports test code (tests.loopback)",
    ]


def heavy_modules_loaded_by(*cli_args: str) -> set[str]:
    script = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from cell.cli import app\n"
        f"result = CliRunner().invoke(app, {list(cli_args)!r})\n"
        "assert result.exit_code == 0, result.output\n"
        "print(' '.join(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'torchvision', 'sapien', 'rtde_control'})))\n"
    )
    completed = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr
    return set(completed.stdout.split())


def test_tree_and_check_load_neither_torch_nor_the_simulator() -> None:
    assert heavy_modules_loaded_by("tree", "configs/components/led.yaml") == set()
    assert heavy_modules_loaded_by("check", "configs/components/led.yaml") == set()
