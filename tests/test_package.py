import importlib.resources
import re

import lipsafe
from lipsafe import quickstart


def test_version_and_typed_marker():
    assert re.fullmatch(r"\d+\.\d+\.\d+", lipsafe.__version__)
    assert importlib.resources.files("lipsafe").joinpath("py.typed").is_file()


def test_quickstart_runs_both_variants(capsys):
    quickstart.main(["--timesteps", "300"])
    out = capsys.readouterr().out
    assert "td3 (rl-zoo: warm-up + noise)" in out and "td3 (noise-free)" in out
    noisy, noise_free = [line for line in out.splitlines() if line.startswith("td3 (")]
    # The noisy variant executes 300 random actions, the noise-free one none.
    assert noisy.split(" | ")[4] == "300.000"
    assert noise_free.split(" | ")[4] == "0.000"
