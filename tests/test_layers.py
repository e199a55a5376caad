"""The layers run one way: service/ -> worker/ -> dem/.  The library (dem/) imports neither
the worker nor the service, and the worker does not import the service; an import anywhere
in a module (at the top or inside a function) counts."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: package -> the top-level packages of this repository it may import
ALLOWED = {"dem": {"dem"}, "worker": {"dem", "worker"}, "service": {"dem", "worker", "service"}}


def imported_modules(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved)."""
    package = path.relative_to(ROOT).with_suffix("").parts[:-1]   # a/b/c.py and a/b/__init__.py: a.b
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = list(package[: len(package) - node.level + 1]) if node.level else []
            names.add(".".join(base + ([node.module] if node.module else [])))
    return names


def test_relative_imports_resolve_to_the_package_they_name():
    names = imported_modules(ROOT / "dem" / "experiments" / "pressing.py")
    assert "dem.engine.simulation" in names and "dem.experiments.common" in names
    assert "dem.experiments.options" in names        # ``from .options import ...`` in a function
    names = imported_modules(ROOT / "dem" / "diagnosis" / "__init__.py")
    assert "dem.diagnosis.diagnose" in names          # ``from .diagnose import ...`` in a package


def test_the_experiments_do_not_reach_up_into_the_diagnosis():
    """The diagnosis runs the experiments, never the other way round."""
    wrong = [f"{path.relative_to(ROOT)} imports {name}"
             for path in sorted((ROOT / "dem" / "experiments").rglob("*.py"))
             for name in imported_modules(path) if name.startswith("dem.diagnosis")]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_no_import_against_the_direction_of_the_layers(package):
    ours = set(ALLOWED)
    wrong = []
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, package
    for path in files:
        for name in imported_modules(path):
            top = name.split(".")[0]
            if top in ours and top not in ALLOWED[package]:
                wrong.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not wrong, "\n".join(wrong)
