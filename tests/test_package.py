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
    controller = {**row, "variant": "safe controller", "return": -54.26}
    better = quickstart.closing_text([controller, {**row, "variant": "safe-lsdpg", "return": -52.04}])
    assert "parks faster than it (-52.04 against -54.26) without a fall" in better
    worse = quickstart.closing_text([controller, {**row, "variant": "safe-lsdpg", "return": -65.0}])
    assert "did not beat it at this budget (-65.00 against -54.26)" in worse and "parks faster" not in worse
    costly = quickstart.closing_text([controller, {**row, "variant": "safe-lsdpg", "return": -50.0,
                                                   "training_cost": 2.0}])  # fmt: skip
    assert "paid 2 in training cost" in costly
