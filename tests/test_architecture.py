"""The layout the architecture promises (docs/architecture.md): the core depends on
nothing above it, and every flight runs the one loop."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ABOVE = ("heli_hil.controllers", "heli_hil.device_sim", "heli_hil.tools")
COMPOSITION_ROOT = ROOT / "heli_hil" / "cli.py"


def imported(path: Path) -> set[str]:
    """Every module `path` imports, at the top or inside a function (lazy imports count)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}
    return names


@pytest.mark.parametrize(
    "path",
    sorted(p for p in (ROOT / "heli_hil").rglob("*.py") if p != COMPOSITION_ROOT),
    ids=lambda p: str(p.relative_to(ROOT)),
)
def test_the_core_imports_nothing_above_it(path):
    above = {m for m in imported(path) if m.startswith(ABOVE)}
    assert not above, f"{path.relative_to(ROOT)} imports {sorted(above)}"


def test_the_check_sees_a_lazy_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from heli_hil.tools import simulate\n")
    assert "heli_hil.tools.simulate" in imported(f)


def test_no_second_loop():
    for folder in ("heli_hil", "controllers", "device_sim", "tools"):
        for p in (ROOT / folder).rglob("*.py"):
            assert "_closed_loop" not in p.read_text(), p
