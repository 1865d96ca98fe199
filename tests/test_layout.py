"""The dependency direction of ARCHITECTURE.md, checked on the source rather than trusted.

Each layer may import only the layers listed for it. A new import that
breaks the direction (say, a learner reaching for the database) fails here
with the file and the import named, before it can spread.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "roar"

# Layer -> the other roar layers it may import. Anything not listed is forbidden.
ALLOWED: dict[str, set[str]] = {
    "roar.settings": set(),
    "roar.vocabulary": set(),
    "roar.shutdown": set(),
    "roar.learners": set(),
    "roar.sim": set(),
    "roar.exploration": {"roar.learners"},
    "roar.ranking": set(),  # replacement as a service: pure, asked by the API and the planner's database adapter
    "roar.lexicon": {"roar.settings"},  # WordNet through nltk: pure; its maintainers' export reads the settings
    "roar.towers": {"roar.planning", "roar.sim"},  # the tower monitor's world on the simulator: needs both
    "roar.tables": set(),  # one description per kind of knowledge table: pure, read by the db layer
    "roar.db": {"roar.settings", "roar.tables", "roar.vocabulary"},
    # the context planner asks a context learner fitted in-process on what towers showed (issue 27)
    "roar.planning": {"roar.db", "roar.learners", "roar.ranking"},  # only its database adapter, checked below
    "roar.seeding": {"roar.db", "roar.lexicon", "roar.planning"},
    "roar.worker": {"roar.db", "roar.learners", "roar.settings", "roar.tables"},
    "roar.api": {"roar.db", "roar.ranking", "roar.settings", "roar.shutdown", "roar.tables", "roar.vocabulary"},
    "roar.reports": set(),
    "roar.cli": {
        "roar.__main__",
        "roar.api",
        "roar.db",
        "roar.exploration",
        "roar.lexicon",
        "roar.planning",
        "roar.reports",
        "roar.seeding",
        "roar.settings",
        "roar.shutdown",
        "roar.sim",
        "roar.towers",
        "roar.worker",
    },
    "roar.__main__": {"roar.cli", "roar.shutdown"},
}


def _layer(dotted: str) -> str:
    return ".".join(dotted.split(".")[:2])


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _roar_imports(path: Path) -> list[tuple[int, str]]:
    """Every absolute ``roar.*`` import in a file, function-local ones included (they count too)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] if node.module != "roar" else [f"roar.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found += [(node.lineno, n) for n in names if n.startswith("roar.")]
    return found


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_layer_is_listed() -> None:
    layers = {_layer(_module(p)) for p in SOURCES}
    assert layers - {"roar"} <= set(ALLOWED), f"add the new layer(s) to ALLOWED: {layers - set(ALLOWED) - {'roar'}}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_follow_the_layering(path: Path) -> None:
    layer = _layer(_module(path))
    allowed = ALLOWED.get(layer, set()) | {layer}
    if layer == "roar.planning" and "adapters" not in path.parts:
        allowed = {layer}  # the planner itself knows ports, not the database
    wrong = [f"line {line}: {name}" for line, name in _roar_imports(path) if _layer(name) not in allowed]
    assert not wrong, f"{path.relative_to(ROOT)} ({layer}) may not import: {wrong}"


def test_sql_is_executed_only_in_roar_db() -> None:
    """SQL lives in roar/db: no other module holds a connection's cursor or executes a statement."""
    executes = re.compile(r"\.(execute|executemany|cursor|copy_expert)\(|\bsql\.SQL\(")
    offenders = [
        f"{p.relative_to(ROOT)}:{n}"
        for p in SOURCES
        if "db" not in p.relative_to(PACKAGE).parts[:1]
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if executes.search(line)
    ]
    assert not offenders, offenders


MAX_FUNCTION_LINES = 80  # the brief's bound: a function longer than a screen hides its second idea


def test_no_function_runs_past_80_lines() -> None:
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = (node.end_lineno or node.lineno) - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, "split these: " + "; ".join(long)
