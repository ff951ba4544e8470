import importlib.resources
import re

import lipsafe
from lipsafe import quickstart


def test_version_and_typed_marker():
    assert re.fullmatch(r"\d+\.\d+\.\d+", lipsafe.__version__)
    assert importlib.resources.files("lipsafe").joinpath("py.typed").is_file()


def test_quickstart_runs_every_variant(capsys):
    quickstart.main(["--timesteps", "300"])
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0]: line.split(" | ") for line in out.splitlines() if " | " in line}
    noisy, noise_free = rows["td3 (rl-zoo: warm-up + noise)"], rows["td3 (noise-free)"]
    lsdpg = rows["lsdpg (from a safe controller)"]
    # Columns: variant, return, cumulative_cost, violating_episodes, random_actions, out_of_support_mean.
    # The noisy variant executes 300 random actions, the noise-free one and LSDPG none.
    assert noisy[4] == "300.000"
    assert noise_free[4] == "0.000" and lsdpg[4] == "0.000"
    # Before learning_starts (500) LSDPG executes the safe detour controller: no cost, no violation.
    assert lsdpg[2] == "0.000" and lsdpg[3] == "0"


def test_validation_wording_and_numpy_scalars():
    import numpy as np
    import pytest

    from lipsafe.validation import check_int, check_number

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
