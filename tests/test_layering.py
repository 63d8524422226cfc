"""The package's shape: imports between sub-packages flow one way (lazy imports and registry strings
included), modules stay short, nothing points at this machine, and each vocabulary has one source."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "horyon"
MAX_LINES = 450
REGISTRY_REF = re.compile(r"^(horyon(?:\.\w+)+):\w+$")


def _unit(module: str) -> str:
    """``horyon.evaluate.runner`` → ``evaluate``; top-level modules are their own unit."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    return ".".join(rel.parts).removesuffix(".__init__")


def _is_type_checking_block(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING"


def import_graph() -> dict[str, dict[str, list[str]]]:
    """unit → imported unit → files, from every ``import`` (at any depth, so lazy ones count) and every
    ``"horyon.x.y:attr"`` registry string. Imports under ``if TYPE_CHECKING:`` are left out: they
    name a type for annotations and never run."""
    graph: dict[str, dict[str, list[str]]] = {}
    for path in PACKAGE.rglob("*.py"):
        module = _module_name(path)
        targets = []
        tree = ast.parse(path.read_text(encoding="utf-8"))
        type_only = {id(n) for node in ast.walk(tree) if _is_type_checking_block(node) for n in ast.walk(node)}
        for node in ast.walk(tree):
            if id(node) in type_only:
                continue
            if isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = module.split(".")[: len(module.split(".")) - node.level + (path.name == "__init__.py")]
                    targets.append(".".join(base + ([node.module] if node.module else [])))
                elif node.module:
                    targets.append(node.module)
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and REGISTRY_REF.match(node.value):
                targets.append(node.value.split(":")[0])
        src = _unit(module)
        for t in targets:
            if t.startswith("horyon.") and _unit(t) != src:
                graph.setdefault(src, {}).setdefault(_unit(t), []).append(str(path.relative_to(PACKAGE.parent)))
    return graph


def cycles(graph: dict[str, dict[str, list[str]]]) -> list[list[str]]:
    """Strongly connected components with more than one unit (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_sub_packages():
    graph = import_graph()
    found = cycles(graph)
    detail = [f"{a} -> {b} ({', '.join(sorted(set(files)))})" for c in found for a in c for b, files in graph.get(a, {}).items() if b in c]
    assert not found, "import cycles: " + "; ".join(detail)


def test_the_checker_sees_lazy_imports_and_registry_strings(tmp_path):
    graph = import_graph()
    assert "correspond" in graph["pipeline"]  # only through "horyon.correspond.sift:SiftCorrespondences"
    assert "weights" in graph["evaluate"]  # only through a lazy import inside a function
    assert cycles({"a": {"b": []}, "b": {"c": []}, "c": {"a": []}}) == [["a", "b", "c"]]


def test_stages_import_their_contracts_from_core_not_from_the_pipeline():
    graph = import_graph()
    for stage in ("localise", "correspond", "match", "registration", "model", "weights", "data", "geometry"):
        assert "pipeline" not in graph.get(stage, {}), f"{stage} imports the pipeline: {graph[stage]['pipeline']}"


def test_core_is_the_bottom_layer():
    """core imports only the leaves ``errors`` and ``io`` (file reading for ``RGBDFrame.from_files``)."""
    graph = import_graph()
    assert set(graph.get("core", {})) <= {"errors", "io"}, graph["core"]
    assert set(graph.get("io", {})) <= {"errors"}


def test_no_module_is_longer_than_the_limit():
    long = {str(p.relative_to(PACKAGE.parent)): n for p in PACKAGE.rglob("*.py") if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_the_package_names_no_path_of_this_machine():
    hits = [str(p.relative_to(PACKAGE.parent)) for p in PACKAGE.rglob("*.py") if "../shared" in p.read_text()]
    assert not hits, f"'../shared' in {hits}: use a required --dataset (or HORYON_DATA) instead"


@pytest.mark.parametrize("command", ["estimate", "evaluate", "benchmark"])
def test_cli_choices_come_from_the_registries(command):
    from horyon.cli import build_parser
    from horyon.data.prompts import PROMPT_TYPES
    from horyon.evaluate.sanity import SANITY_METHODS
    from horyon.pipeline.registry import AUTO, CORRESPONDENCES, LOCALISERS, MASK_MODES

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices[command]
    choices = {a.dest: set(a.choices) for a in sub._actions if a.choices}
    extra = set() if command == "estimate" else set(SANITY_METHODS)
    assert choices["method"] == set(CORRESPONDENCES) | extra
    assert choices["crop"] - {AUTO} == set(LOCALISERS)
    assert choices["mask"] - {AUTO} == set(MASK_MODES)
    if command != "estimate":
        assert choices["prompt_type"] == set(PROMPT_TYPES)
    dests = {a.dest for a in sub._actions}
    assert {"overrides", "device"} <= dests  # --set KEY=VALUE and --device on every command that runs a method
