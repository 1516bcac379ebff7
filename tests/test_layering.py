"""Lower layers never import higher ones: every import inside the package (at module level or
inside a function) is checked against the declared layer order below."""
import ast
import pathlib

import rlmpc_jax

PACKAGE = pathlib.Path(rlmpc_jax.__file__).resolve().parent

# Low to high. A module may import the modules of lower layers and its own package's modules
# (qp.admm may import qp.dense); a module of the same layer or a higher one is a violation.
LAYERS = (
    # foundations: no robot, no controller
    ("rlmpc_jax", "precision", "checks", "files", "compat", "intervals", "rotations", "types",
     "signals"),
    # the one key=value parser of the entry points (checks output paths with `files`)
    ("cli",),
    # the command line of the scripts in tools/: --help from the docstring, `flag VALUE`
    ("script_cli",),
    # robot facts, the QP solvers, gait clocks, the scenarios' random draws
    ("robots", "qp", "gait", "conditions"),
    # kinematics, scenes, the convex MPC
    ("kinematics", "scene", "mpc"),
    # swing legs, the robot twin's plant model, state estimation
    ("swing", "twin", "estimator"),
    ("controller",),
    ("observation",),
    # the robot's own step, sense -> estimate -> control -> actuate, both loops'
    ("onboard",),
    # policies (numpy inference, export), the PPO loop
    ("policy", "ppo_loop"),
    # a picture of a run's time series (numpy and matplotlib only)
    ("plots",),
    # the two loops that run the controller: MJX env and the CPU deployment loop
    ("envs", "deploy"),
    # what runs the loops: evaluation, training, benchmarks
    ("evaluate", "train", "bench", "export"),
    ("experiments",),
)


def _unit(module: str) -> str:
    """The layer unit of a dotted module name: 'rlmpc_jax.qp.admm' -> 'qp'."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _layer_of() -> dict:
    return {unit: i for i, layer in enumerate(LAYERS) for unit in layer}


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: pathlib.Path):
    """(line, imported rlmpc_jax module) of every import in the file."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("rlmpc_jax"):
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "rlmpc_jax":  # from rlmpc_jax import a, b: modules or names
                for alias in node.names:
                    is_module = ((PACKAGE / f"{alias.name}.py").is_file()
                                 or (PACKAGE / alias.name).is_dir())
                    yield node.lineno, f"rlmpc_jax.{alias.name}" if is_module else "rlmpc_jax"
            elif node.module.startswith("rlmpc_jax."):
                yield node.lineno, node.module


def violations() -> list[str]:
    layer_of = _layer_of()
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module_name(path)
        unit = _unit(module)
        if unit not in layer_of:
            found.append(f"{module}: not in the declared layers (add it to LAYERS)")
            continue
        for line, imported in _imports(path):
            target = _unit(imported)
            if target == unit:
                continue  # its own package (or itself)
            if target not in layer_of:
                found.append(f"{module}:{line} imports {imported}, not in the declared layers")
            elif layer_of[target] >= layer_of[unit] and target != "rlmpc_jax":
                found.append(f"{module}:{line} imports {imported} (layer {layer_of[target]}) "
                             f"from layer {layer_of[unit]}")
    return found


def test_no_module_imports_its_own_layer_or_a_higher_one():
    assert violations() == []


def test_the_check_catches_an_upward_import(tmp_path, monkeypatch):
    """The checker itself: a low module importing the controller is reported."""
    fake = tmp_path / "rlmpc_jax"
    fake.mkdir()
    (fake / "__init__.py").write_text("")
    (fake / "controller.py").write_text("")
    (fake / "gait.py").write_text("from rlmpc_jax import controller\n")
    (fake / "unknown_module.py").write_text("")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", fake)
    found = violations()
    assert any(v.startswith("rlmpc_jax.gait:1 imports rlmpc_jax.controller") for v in found)
    assert any("unknown_module: not in the declared layers" in v for v in found)


def test_the_design_documents_layer_table_is_this_order():
    """docs/design.md's table of layers (its modules column, top to bottom) is LAYERS."""
    import re

    text = (PACKAGE.parents[1] / "docs" / "design.md").read_text()
    table = text[text.index("| layer | modules |"):].split("\n\n", 1)[0]
    rows = [line for line in table.splitlines()[2:] if line.startswith("|")]
    documented = [tuple(re.findall(r"`([a-z_]+)/?`", row.split("|")[2])) for row in rows]
    assert documented == [tuple(u for u in layer if u != "rlmpc_jax") for layer in LAYERS]


# Files a concept each (docs/design.md): a module over this many lines, or a function over
# that many, is a sign that a concept wants a file or a named piece of its own.
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 600, 80


def sizes_over_limits(package: pathlib.Path) -> list[str]:
    """Every module of `package` over MAX_MODULE_LINES lines and every function (nested ones
    too, decorators and docstring included) over MAX_FUNCTION_LINES, as 'path: what (lines)'."""
    over = []
    for path in sorted(package.rglob("*.py")):
        text = path.read_text()
        name = path.relative_to(package.parent)
        if (lines := len(text.splitlines())) > MAX_MODULE_LINES:
            over.append(f"{name}: module ({lines} lines)")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([node.lineno] + [d.lineno for d in node.decorator_list])
                if (lines := node.end_lineno - first + 1) > MAX_FUNCTION_LINES:
                    over.append(f"{name}: {node.name} ({lines} lines)")
    return over


def test_no_module_over_600_lines_and_no_function_over_80():
    assert sizes_over_limits(PACKAGE) == []


def test_the_size_check_catches_a_long_function_and_a_long_module(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    (package / "long_function.py").write_text(f"def f():\n{body}\n")
    (package / "long_module.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    (package / "fine.py").write_text("def g():\n    return 1\n")
    assert sizes_over_limits(package) == ["pkg/long_function.py: f (81 lines)",
                                          "pkg/long_module.py: module (601 lines)"]
