"""The package's folders are its layers: imports run one way (env helpers, learner, baselines, experiments,
trainer, CLI), never in a cycle, and never from inside a function, where they would hide one."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = {"tandem3d_ms": "tandem3d_ms", "tasks": "tandem3d_ms.tasks", "agents": "tandem3d_ms.agents",
           "train": "tandem3d_ms.train", "assets": "tandem3d_ms.assets"}  # pyproject.toml's package-dir
LAYERS = [("env", ("tandem3d_ms.env", "tandem3d_ms.tasks", "tandem3d_ms.agents", "tandem3d_ms.assets")),
          ("learner", ("tandem3d_ms.learner",)), ("baselines", ("tandem3d_ms.baselines",)),
          ("experiments", ("tandem3d_ms.experiments",)), ("train", ("tandem3d_ms.train",)),
          ("cli", ("tandem3d_ms.cli",))]


def modules() -> dict[str, Path]:
    found = {}
    for folder, package in FOLDERS.items():
        for path in (ROOT / folder).rglob("*.py"):
            if "__pycache__" in path.parts or (folder == "tandem3d_ms" and path.parts[-2] in ("tasks", "agents")):
                continue
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            name = ".".join((package, *parts))
            found[name[:-len(".__init__")] if name.endswith(".__init__") else name] = path
    return found


def layer(module: str) -> int:
    for index, (_, prefixes) in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return index
    raise AssertionError(f"{module} is in no layer")


def imports(path: Path, known: set[str]) -> list[tuple[str, int, bool]]:
    """(imported module, line, inside a function or class) for each import of the package's own modules."""
    found = []

    def visit(node, nested: bool):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                names = [f"{child.module}.{a.name}" if f"{child.module}.{a.name}" in known else child.module
                         for a in child.names]
            else:
                visit(child, nested or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)))
                continue
            for name in names:
                while name not in known and "." in name:
                    name = name.rsplit(".", 1)[0]
                if name in known:
                    found.append((name, child.lineno, nested))

    visit(ast.parse(path.read_text()), False)
    return found


def test_imports_run_one_way_at_module_level_without_cycles():
    found = modules()
    assert {"tandem3d_ms.env.objects", "tandem3d_ms.learner.models", "tandem3d_ms.baselines.explorers",
            "tandem3d_ms.experiments.methods", "tandem3d_ms.train.ppo", "tandem3d_ms.cli"} <= set(found)
    graph, problems = {}, []
    for module, path in found.items():
        where = f"{path.relative_to(ROOT)}"
        graph[module] = set()
        for target, line, nested in imports(path, set(found)):
            if target == module:
                continue
            if nested:
                problems.append(f"{where}:{line} imports {target} inside a function")
            if target == "tandem3d_ms" and module != "tandem3d_ms":
                problems.append(f"{where}:{line} imports the package root (it registers the env, importing the "
                                "layers)")
                continue
            if module != "tandem3d_ms" and layer(target) > layer(module):
                problems.append(f"{where}:{line}: {LAYERS[layer(module)][0]} imports {LAYERS[layer(target)][0]} "
                                f"({target})")
            graph[module].add(target)
    assert not problems, "\n".join(problems)

    state: dict[str, int] = {}

    def cycle_from(node, trail):
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return trail + [node, nxt]
            if nxt not in state and (found_cycle := cycle_from(nxt, trail + [node])):
                return found_cycle
        state[node] = 2
        return None

    for module in sorted(graph):
        if module not in state and (cycle := cycle_from(module, [])):
            raise AssertionError("import cycle: " + " -> ".join(cycle))


def test_the_layers_check_finds_an_upward_and_a_hidden_import(tmp_path):
    """The check above can fail: a learner module importing an experiment, and doing it inside a function."""
    path = tmp_path / "probe.py"
    path.write_text("from tandem3d_ms.env import objects\n\n"
                    "def f():\n    from tandem3d_ms.experiments import methods\n")
    known = {"tandem3d_ms.env.objects", "tandem3d_ms.experiments.methods", "tandem3d_ms.env",
             "tandem3d_ms.experiments"}
    found = imports(path, known)
    assert found == [("tandem3d_ms.env.objects", 1, False), ("tandem3d_ms.experiments.methods", 4, True)]
    assert layer("tandem3d_ms.experiments.methods") > layer("tandem3d_ms.learner.models")
