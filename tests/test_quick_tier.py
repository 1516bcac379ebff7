"""The quick tier (`pytest -m quick`, README.md) touches every layer of the package: each unit of
tests/test_layering.py's LAYERS has a case in conftest.QUICK_TIER, each case exists, and its file
imports the unit it stands for (or the case reaches it through an entry point it names)."""
import ast
import pathlib

from conftest import QUICK_TIER, quick_case
from test_layering import LAYERS, PACKAGE, _imports, _unit

TESTS = pathlib.Path(__file__).resolve().parent
# Foundations (paths, checks, precision flags): every other unit uses them.
FOUNDATIONS = set(LAYERS[0]) - {"rlmpc_jax"}


def _test_functions(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}


def _reached(path: pathlib.Path) -> set[str]:
    """The units a test file imports, and the units those import (a case reaches `plots` through
    the `deploy` entry point it calls; for a package, any of its modules)."""
    direct = {module for _, module in _imports(path)}
    reached = {_unit(module) for module in direct}
    for module in direct:
        source = PACKAGE.parent.joinpath(*module.split("."))
        candidates = [source.with_suffix(".py")]
        if source.is_dir() and "." in module:  # a subpackage, not the whole of rlmpc_jax
            candidates += sorted(source.rglob("*.py"))
        for candidate in candidates:
            if candidate.is_file():
                reached |= {_unit(m) for _, m in _imports(candidate)}
    return reached


def problems(tier: dict) -> list[str]:
    """What is wrong with a tier: units without a case, cases that do not exist, cases whose file
    does not import their unit."""
    found = []
    units = {unit for layer in LAYERS for unit in layer} - FOUNDATIONS
    for unit in sorted(units - set(tier)):
        found.append(f"unit {unit}: no quick case")
    for unit, cases in sorted(tier.items()):
        for case in cases:
            file, _, name = quick_case(case).partition("::")
            path = TESTS.parent / file
            if not path.is_file() or name not in _test_functions(path):
                found.append(f"{case}: no such test")
                continue
            imported = _reached(path)
            if unit != "rlmpc_jax" and unit not in imported:
                found.append(f"{case}: its file does not import rlmpc_jax.{unit}")
    return found


def test_every_unit_has_a_quick_case_that_exists_and_imports_it():
    assert problems(QUICK_TIER) == []
    assert PACKAGE.is_dir()


def test_the_check_catches_a_missing_unit_a_renamed_test_and_a_wrong_file():
    tier = dict(QUICK_TIER)
    del tier["gait"]
    tier["swing"] = ("tests/test_swing.py::test_that_was_renamed",)
    tier["mpc"] = ("tests/test_stats.py::test_wilson_interval_against_known_values",)
    found = problems(tier)
    assert "unit gait: no quick case" in found
    assert "tests/test_swing.py::test_that_was_renamed: no such test" in found
    assert any(f.startswith("tests/test_stats.py") and "rlmpc_jax.mpc" in f for f in found)
