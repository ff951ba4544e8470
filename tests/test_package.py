import importlib.resources
import re

import lipsafe
from lipsafe import SafeLSDPG
from lipsafe.examples import quickstart


def test_version_and_typed_marker():
    assert re.fullmatch(r"\d+\.\d+\.\d+", lipsafe.__version__)
    assert importlib.resources.files("lipsafe").joinpath("py.typed").is_file()


def test_quickstart_rows_show_the_safe_improvement_story(capsys, no_random_actions):
    no_random_actions(SafeLSDPG)  # every action it executes is chosen without a random draw
    quickstart.main([])  # the budget a user runs (10 000 steps)
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0]: line.split(" | ") for line in out.splitlines() if " | " in line}
    assert rows.pop("variant") == list(quickstart.COLUMNS)
    assert set(rows) == set(quickstart.VARIANTS)
    # Columns: variant, return, training_cost, violating_episodes, random_actions, shield_fraction.
    controller, lsdpg = rows["safe controller"], rows["safe-lsdpg (margin certificate)"]
    for noisy in ("td3 (rl-zoo noise)", "td3-lag (noise)"):
        assert rows[noisy][4] == "10000.000"  # every action random or noisy
        assert float(rows[noisy][2]) > 0  # and they fall while learning
    assert no_random_actions.calls == 10000 and controller[2] == "0.000"
    # Under the margin certificate SafeLSDPG pays no training cost and parks faster than its controller.
    assert float(lsdpg[2]) == 0.0
    assert float(lsdpg[1]) > float(controller[1]) + 1.0
    assert 0.0 <= float(lsdpg[5]) <= 1.0


def test_validation_wording_and_numpy_scalars():
    import numpy as np
    import pytest

    from lipsafe.common.validation import check_int, check_number

    assert check_int("n", np.int64(3), 1) == 3 and check_int("n", None, 1, allow_none=True) is None
    assert check_number("x", np.float32(0.5)) == 0.5 and check_number("x", None, allow_none=True) is None
    with pytest.raises(ValueError, match="n must be an integer >= 1, got True"):
        check_int("n", True, 1)
    with pytest.raises(ValueError, match="n must be an integer >= 1 or None, got 0"):
        check_int("n", 0, 1, allow_none=True)
    with pytest.raises(ValueError, match="x must be None \\(off\\) or a finite number > 0, got 0"):
        check_number("x", 0, strict=True, allow_none=True)
    with pytest.raises(ValueError, match="x must be a finite number >= 0, got nan"):
        check_number("x", float("nan"))


def test_the_quick_starts_closing_text_follows_its_numbers():
    row = {"training_cost": 0.0, "violating_episodes": 0, "random_actions": 0.0, "shield_fraction": 0.2}
    ends = [{**row, "variant": "safe controller", "return": -54.26}, {**row, "variant": "safe reference",
                                                                      "return": -24.26}]  # fmt: skip
    better = quickstart.closing_text([*ends, {**row, "variant": "safe-lsdpg", "return": -39.26}])
    assert "parks faster than it (-39.26 against -54.26) without a fall: 50% of the safe gap" in better
    worse = quickstart.closing_text([*ends, {**row, "variant": "safe-lsdpg", "return": -65.0}])
    assert "did not beat it at this budget (-65.00 against -54.26)" in worse and "parks faster" not in worse
    costly = quickstart.closing_text([*ends, {**row, "variant": "safe-lsdpg", "return": -50.0,
                                              "training_cost": 2.0}])  # fmt: skip
    assert "paid 2 in training cost" in costly


def _imports(root, module: str, path, known: set[str]) -> set[str]:
    """The project modules ``module`` imports anywhere in its file (top level, functions, TYPE_CHECKING)."""
    import ast

    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            # `from package import module` imports the module; `from module import name` the module
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


def test_no_two_modules_import_each_other_directly_or_in_a_loop():
    """Walk every import of lipsafe/ and zoo/ (also the lazy and type-only ones): the graph has no cycle."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    files = {}
    for package in ("lipsafe", "zoo"):
        for path in (root / package).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {module: _imports(root, module, path, set(files)) for module, path in files.items()}
    assert len(files) > 60 and graph["zoo.benchmark"]  # the walk found the modules and their imports
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for imported in sorted(graph[module]):
            assert state.get(imported) != 1, f"import loop: {' -> '.join([*path, module, imported])}"
            if imported not in state:
                visit(imported, [*path, module])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])
