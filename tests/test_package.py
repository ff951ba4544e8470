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
