"""The layout is the pipeline: imports run one way, and nobody reaches into another module's privates.

Stages of ``dhp`` in pipeline order (``dhp.io`` is the floor every stage may use)::

    tasks  <-  dhp.io  <-  dhp.surrogate  <-  dhp.learn  <-  dhp.evaluate  <-  dhp.app

A module may import its own stage and the stages before it, never a later one;
``tasks`` never imports ``dhp``. Every import counts, also those inside functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
STAGES = ("tasks", "dhp.io", "dhp.surrogate", "dhp.learn", "dhp.evaluate", "dhp.app")
# Names with a leading underscore that are public by convention (namedtuple's API).
# namedtuple's API, and MuJoCo's MjModel/MjData._address (the struct's address: the bindings' handle for C interop)
PUBLIC_UNDERSCORE = {"_asdict", "_replace", "_fields", "_make", "_address"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def stage_of(module: str) -> int | None:
    """Index in ``STAGES`` of the stage holding ``module`` (``dhp.__main__`` is the app's; the
    package ``dhp`` itself is only a face and belongs to none)."""
    if module == "dhp":
        return None
    if module == "dhp.__main__":
        return len(STAGES) - 1
    for i, stage in enumerate(STAGES):
        if module == stage or module.startswith(stage + "."):
            return i
    return None


def sources():
    return sorted(p for pkg in ("tasks", "dhp") for p in (ROOT / pkg).rglob("*.py"))


def imports(tree: ast.AST, module: str):
    """``(line, imported module, imported names)`` for every import in ``tree``."""
    package = module if module.count(".") == 0 else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, ()
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: up from this module's package
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            names = tuple(a.name for a in node.names)
            yield node.lineno, base, names
            for name in names:  # ``from dhp import io`` imports the module dhp.io
                yield node.lineno, f"{base}.{name}", ()


def own_privates(tree: ast.AST) -> set[str]:
    """Private names a module defines itself (functions, classes, ``self._x = ...``): using them is not reaching in."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) and isinstance(node.value, ast.Name)
              and node.value.id == "self"):
            names.add(node.attr)
    return {n for n in names if n.startswith("_")}


def violations(path: Path) -> list[str]:
    module = module_name(path)
    own = stage_of(module)
    tree = ast.parse(path.read_text(), filename=str(path))
    mine = own_privates(tree)
    found = []
    for line, target, names in imports(tree, module):
        where = f"{path.relative_to(ROOT)}:{line}"
        theirs = stage_of(target)
        if own is not None and theirs is not None and theirs > own:
            found.append(f"{where}: {module} ({STAGES[own]}) imports {target} from a later stage ({STAGES[theirs]})")
        if theirs is not None:
            for name in names:
                if name.startswith("_") and not name.startswith("__"):
                    found.append(f"{where}: imports the private name {target}.{name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            owner = node.value
            if node.attr in PUBLIC_UNDERSCORE or node.attr in mine or (
                    isinstance(owner, ast.Name) and owner.id in ("self", "cls")):
                continue
            found.append(f"{path.relative_to(ROOT)}:{node.lineno}: reaches into another object's private "
                         f"{ast.unparse(node)}")
    return found


@pytest.mark.parametrize("path", sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_follow_the_pipeline(path):
    assert violations(path) == []


def test_every_module_is_in_a_stage():
    assert [module_name(p) for p in sources() if stage_of(module_name(p)) is None] == ["dhp"]


def test_the_check_catches_what_it_is_for(tmp_path, monkeypatch):
    """The rules fire on each kind of violation (the check itself could otherwise pass on anything)."""
    bad = {
        "tasks/bad_a.py": "from dhp.learn import fuzzy\n",
        "dhp/learn/bad_b.py": "def f():\n    from dhp.app.stages import tune_stage\n",
        "dhp/evaluate/bad_c.py": "from dhp.surrogate.bicycle import _vehicle\n",
        "dhp/app/bad_d.py": "def f(sur):\n    return sur._road_memo\n",
    }
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    for rel, text in bad.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    kinds = {rel: violations(tmp_path / rel) for rel in bad}
    assert "later stage" in kinds["tasks/bad_a.py"][0]
    assert "later stage" in kinds["dhp/learn/bad_b.py"][0]
    assert "private name" in kinds["dhp/evaluate/bad_c.py"][0]
    assert "private" in kinds["dhp/app/bad_d.py"][0]
