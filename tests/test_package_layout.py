"""The tree shows the method apart from its stand-ins: the method's modules never import the toy world, the
pictures/widgets or the applications (not even lazily inside a function)."""
import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "artdeco_lite"
FORBIDDEN = ("artdeco_lite.toy", "artdeco_lite.ui", "artdeco_lite.apps")
METHOD = sorted(p for p in PKG.glob("*.py") if p.name not in ("__init__.py", "__main__.py"))
NEUTRAL = sorted([*PKG.glob("fast/*.py"), *PKG.glob("adapters/*.py")])  # fast paths and real-prior adapters


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports anywhere in its body, as absolute dotted names."""
    package = ".".join(path.relative_to(PKG.parent).with_suffix("").parts[:-1])
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            if node.level:
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)
    return found


@pytest.mark.parametrize("path", METHOD + NEUTRAL, ids=lambda p: str(p.relative_to(PKG)))
def test_method_modules_never_import_stand_ins(path):
    bad = sorted(m for m in imported_modules(path) if m.startswith(FORBIDDEN))
    assert not bad, f"{path.relative_to(PKG)} imports {bad}: the method must not depend on toy/ui/apps"


def test_the_checker_sees_relative_and_lazy_imports(tmp_path):
    fake = PKG / "toy" / "_probe_for_layout_test.py"
    assert "artdeco_lite.ui.viz" in imported_modules(PKG / "ui" / "fieldviz.py") or \
        "artdeco_lite.ui.viz.CAMERA" in imported_modules(PKG / "ui" / "fieldviz.py")
    assert any(m.startswith("artdeco_lite.toy") for m in imported_modules(PKG / "apps" / "demo.py"))
    assert not fake.exists()


def test_subpackages_exist_and_say_what_they_hold():
    for sub in ("toy", "ui", "fast", "adapters", "apps"):
        init = PKG / sub / "__init__.py"
        assert init.is_file() and len(init.read_text().strip()) > 40, sub
