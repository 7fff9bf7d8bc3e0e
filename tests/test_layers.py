"""The layers of docs/architecture.md: imports run one way, and the light commands stay light."""

from __future__ import annotations

import ast
import subprocess
import sys

from tests.conftest import ROOT

# core <- behaviors, models, sim, ur (adapters: none imports another) <- cell (the application shell)
# <- benchmarks, scripts (tooling that measures the product; never imported by it)
LAYER = {"core": 0, "behaviors": 1, "models": 1, "sim": 1, "ur": 1, "cell": 2, "benchmarks": 3, "scripts": 4}
# The shell's own rooms (every module of cell/ lives in one): running (the session, the runners and
# their records) at the bottom; evaluation and commissioning on it; the viewer and the fleet (each
# with its extras) above those; the CLI on top.
SHELL_LAYER = {"cell.running": 0, "cell.evaluation": 1, "cell.commissioning": 1, "cell.viewer": 2, "cell.fleet": 2, "cell.cli": 3}
VENDOR = {"torch": "torch", "torchvision": "torch", "py_trees": "py_trees", "sapien": "sapien",
          "rtde_control": "ur_rtde", "rtde_receive": "ur_rtde", "rtde_io": "ur_rtde", "cv2": "opencv",
          "onnx": "onnx", "onnxruntime": "onnx", "onnxscript": "onnx", "ray": "ray", "mlflow": "mlflow",
          "starlette": "asgi", "uvicorn": "asgi", "playwright": "playwright", "matplotlib": "matplotlib"}
EVERYTHING = set(VENDOR.values())
ALLOWED_VENDORS = {
    "core": {"opencv"},
    "behaviors": {"py_trees", "opencv"},
    "models": {"torch", "opencv", "onnx"},
    "sim": {"sapien", "opencv"},
    "ur": {"ur_rtde", "opencv"},
    # the shell may load what it runs (lazily); it never drives a simulator or arm itself
    "cell.running": {"py_trees", "torch", "opencv"},
    "cell.evaluation": {"py_trees", "torch", "opencv", "matplotlib"},
    "cell.commissioning": {"py_trees", "opencv", "matplotlib"},
    "cell.viewer": {"py_trees", "torch", "opencv", "matplotlib", "asgi"},
    "cell.fleet": {"py_trees", "torch", "opencv", "matplotlib", "ray", "mlflow"},
    "cell.cli": {"py_trees", "torch", "opencv", "matplotlib"},
    "benchmarks": EVERYTHING,
    "scripts": EVERYTHING,
}


def imported_modules(source: str, with_names: bool = False) -> set[str]:
    """Every module a source imports, at the top or inside a function (lazy imports count too), and
    every module named by a literal `importlib.import_module("...")`; `with_names`: also `X.name`
    for every `from X import name` (which may be a module)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            if with_names:
                names.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            names.add(node.args[0].value)
    return names


def module_name(path: str) -> str:
    parts = path.removesuffix(".py").split("/")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def room(module: str) -> str:
    """`cell.viewer.app` -> `cell.viewer`; other packages: the top (`cell` itself for a module outside every room)."""
    top = module.split(".")[0]
    if top != "cell":
        return top
    for name in SHELL_LAYER:
        if module == name or module.startswith(name + "."):
            return name
    return "cell"


def violations(sources: dict[str, str]) -> list[str]:
    """`package/module.py` -> source; one line per import that breaks the layering."""
    found = []
    for path, source in sorted(sources.items()):
        package, here = path.split("/")[0], room(module_name(path))
        for module in sorted(imported_modules(source)):
            top = module.split(".")[0]
            if top == "tests":
                found.append(f"{path}: imports test code ({module})")
            elif top in LAYER and top != package:
                if LAYER[top] >= LAYER[package]:
                    found.append(f"{path}: {package} (layer {LAYER[package]}) imports {module} (layer {LAYER[top]})")
            elif top == "cell" and package == "cell" and room(module) != here:
                if SHELL_LAYER.get(room(module), 0) >= SHELL_LAYER.get(here, 0):
                    found.append(f"{path}: {here} imports {module} ({room(module)}, not below it)")
            elif top in VENDOR and VENDOR[top] not in ALLOWED_VENDORS.get(here, set()):
                found.append(f"{path}: {here} imports {VENDOR[top]} ({module})")
    return found


def import_cycles(sources: dict[str, str]) -> list[list[str]]:
    """Every circle of modules importing each other (lazy imports included), by Tarjan's algorithm."""
    modules = {module_name(path): source for path, source in sources.items()}
    graph = {name: sorted(m for m in imported_modules(source, with_names=True) if m in modules and m != name)
             for name, source in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for successor in graph[node]:
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for name in sorted(graph):
        if name not in index:
            visit(name)
    return cycles


def production_sources() -> dict[str, str]:
    return {
        str(path.relative_to(ROOT)): path.read_text(encoding="utf-8")
        for package in LAYER for path in (ROOT / package).rglob("*.py")
    }


def test_imports_run_one_way() -> None:
    sources = production_sources()
    assert len(sources) > 40 and all(package in {p.split("/")[0] for p in sources} for package in LAYER)
    assert violations(sources) == []


def test_every_module_of_the_shell_lives_in_a_room() -> None:
    loose = [path for path in production_sources() if path.startswith("cell/") and room(module_name(path)) == "cell"
             and path != "cell/__init__.py"]
    assert loose == []
    assert room("cell.running.session") == "cell.running" and room("cell.cli.main") == "cell.cli"


def test_no_modules_import_each_other() -> None:
    assert import_cycles(production_sources()) == []


def test_a_back_edge_or_a_vendor_sdk_in_the_wrong_layer_is_caught() -> None:
    sources = production_sources()
    sources["core/geometry.py"] += "\nfrom behaviors import keys\n"
    sources["behaviors/servo.py"] += "\ndef f():\n    import torch\n"
    sources["sim/backend.py"] += "\nimport ur.arm\n"
    sources["ur/arm.py"] += "\nfrom tests.loopback import constants\n"
    sources["cell/running/runner.py"] += "\nfrom cell.fleet.mlflow_tracking import open_tracker\n"
    sources["cell/running/records.py"] += "\nimport importlib\nimportlib.import_module('mlflow')\n"
    sources["scripts/benchmark_viewer.py"] += "\nfrom tests.conftest import ROOT\n"
    sources["cell/viewer/app.py"] += "\nfrom cell.cli.shared import app\n"
    assert violations(sources) == [
        "behaviors/servo.py: behaviors imports torch (torch)",
        "cell/running/records.py: cell.running imports mlflow (mlflow)",
        "cell/running/runner.py: cell.running imports cell.fleet.mlflow_tracking (cell.fleet, not below it)",
        "cell/viewer/app.py: cell.viewer imports cell.cli.shared (cell.cli, not below it)",
        "core/geometry.py: core (layer 0) imports behaviors (layer 1)",
        "scripts/benchmark_viewer.py: imports test code (tests.conftest)",
        "sim/backend.py: sim (layer 1) imports ur.arm (layer 1)",
        "ur/arm.py: imports test code (tests.loopback)",
    ]


def test_a_circle_hidden_in_a_function_is_caught() -> None:
    sources = production_sources()
    sources["models/inference.py"] += "\ndef f():\n    from models.export import serve_with_onnx\n"
    assert ["models.export", "models.inference"] in import_cycles(sources)


def heavy_modules_loaded_by(*cli_args: str) -> set[str]:
    script = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from cell.cli.main import app\n"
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
