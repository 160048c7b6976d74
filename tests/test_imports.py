"""The packages' import graph, read from the source (every import: module level, inside functions,
and type-only ones under TYPE_CHECKING): insta_dm may import vis_annotate, never the reverse, and no
two modules import each other, directly or around a circle."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO as ROOT

import vis_annotate

PACKAGES = ("vis_annotate", "insta_dm")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def _resolve(name: str) -> str:
    """A module's name now (the old names of moved modules import the moved module)."""
    return vis_annotate.MOVED.get(name, name)


def imported(path: Path, name: str, known: set[str]) -> set[str]:
    """The project modules ``path`` (module ``name``) imports, old names of moved modules resolved."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            # `from a.b import c`: c is a module of a.b or a name in it.
            targets = [f"{base}.{a.name}" if _resolve(f"{base}.{a.name}") in known else base for a in node.names]
        else:
            continue
        for target in map(_resolve, targets):
            if target in known and target != name:
                found.add(target)
    return found


def graph() -> dict[str, set[str]]:
    known = modules()
    names = set(known)
    return {name: imported(path, name, names) for name, path in known.items()}


def test_no_vis_annotate_module_imports_insta_dm():
    offenders = {m: sorted(t for t in ts if t.split(".")[0] == "insta_dm") for m, ts in graph().items()}
    assert {m: ts for m, ts in offenders.items() if m.startswith("vis_annotate") and ts} == {}


#: What insta_dm may import of vis_annotate (docs/ARCHITECTURE.md, "The seam"): what both tools
#: share, nothing of the annotation itself.
SEAM = {
    "vis_annotate.errors",
    "vis_annotate.models.weights",
    "vis_annotate.progress",
    "vis_annotate.run.lock",
    "vis_annotate.sources",
    "vis_annotate.sources.kitti",
    "vis_annotate.writers.atomic",
    "vis_annotate.writers.mots",
}


def test_insta_dm_imports_of_vis_annotate_only_what_architecture_md_names():
    used = {t for m, ts in graph().items() if m.startswith("insta_dm") for t in ts if t.startswith("vis_annotate")}
    assert used == SEAM  # a new import: name it in the seam's paragraph, or keep the annotation out
    documented = (ROOT / "docs" / "ARCHITECTURE.md").read_text().split("**The seam.**", 1)[1].split("\n\n", 1)[0]
    assert [m for m in sorted(SEAM) if f"`{m}`" not in documented] == []


def test_no_import_cycles():
    edges = graph()
    # Tarjan's strongly connected components: a component of more than one module is a circle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert circles == []


def test_the_graph_sees_type_only_and_function_level_imports(tmp_path):
    # The reader the two tests rely on: both kinds of import count.
    source = tmp_path / "m.py"
    source.write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from vis_annotate.track.state import Track\n"
        "def f():\n    from vis_annotate import runner\n"
    )
    found = imported(source, "vis_annotate.m", set(modules()))
    assert found == {"vis_annotate.track.state", "vis_annotate.run.runner"}


def test_the_top_level_of_vis_annotate_holds_at_most_a_dozen_modules():
    loose = sorted(p.name for p in (ROOT / "vis_annotate").glob("*.py"))
    assert len(loose) <= 12, loose


def test_every_package_is_shipped():
    # pyproject.toml lists the packages by hand: a folder left out works from the checkout (the
    # editable install finds it) and is missing from a wheel.
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {module_name(init) for package in PACKAGES for init in (ROOT / package).rglob("__init__.py")}
    assert found - listed == set()
