"""The documentation carries itself: every repository path the README, docs/ and the docstrings cite
exists, and every relative link of the README and docs/ resolves."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TEXTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SOURCES = [*sorted((ROOT / "lipsafe").rglob("*.py")), *sorted((ROOT / "zoo").rglob("*.py")),
           *sorted((ROOT / "benchmarks").glob("*.py"))]  # fmt: skip
PATH = re.compile(r"(?<![\w/.])((?:benchmarks|docs|lipsafe|zoo|tests)/[\w./-]*\w)")
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


@pytest.mark.parametrize("text", TEXTS + SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_cited_paths_exist(text):
    missing = {
        path
        for path in PATH.findall(text.read_text())
        if "*" not in path and not (ROOT / path).exists() and not (ROOT / f"{path}.py").exists()
    }
    assert not missing, f"{text.relative_to(ROOT)} cites paths that do not exist: {sorted(missing)}"


@pytest.mark.parametrize("text", TEXTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(text):
    links = [link for link in LINK.findall(text.read_text()) if "://" not in link]
    missing = [link for link in links if not (text.parent / link).exists()]
    assert not missing, f"{text.relative_to(ROOT)} links to files that do not exist: {missing}"


def test_no_file_points_outside_the_repository():
    for path in TEXTS + SOURCES:
        assert "../shared" not in path.read_text() and "DESIGN.md" not in path.read_text(), path


def test_the_readme_results_tables_are_the_generated_ones():
    """The README's numbers are ``results_page.py --print`` of the committed runs, never typed by hand."""
    import subprocess
    import sys

    command = [sys.executable, "benchmarks/results_page.py", "--print", "safe_improvement_default",
               "safe_improvement_peers"]  # fmt: skip
    tables = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    readme = (ROOT / "README.md").read_text()
    assert tables in readme
    mujoco = [sys.executable, "benchmarks/results_page.py", "--print", "mujoco_peer"]
    returns = subprocess.run(mujoco, cwd=ROOT, capture_output=True, text=True, check=True).stdout.split("\n\n")
    assert "\n\n".join(returns[:2]).strip() in readme  # the return table (the tasks report no cost)


def test_every_key_lsdpg_and_safe_lsdpg_log_is_documented():
    """Every ``train/``, ``safety/``, ``lipschitz/`` and ``knn/`` key that LSDPG (both explorations) and
    SafeLSDPG (cost critic and margin certificate) log under SafetyMetricsCallback is in docs/guide.md."""
    from stable_baselines3.common.logger import Logger

    from lipsafe import LSDPG, SafeLSDPG, SafetyMetricsCallback
    from lipsafe.envs import cautious_detour_controller

    seen: set[str] = set()

    class Keys(Logger):
        def record(self, key, value, exclude=None):
            seen.add(key)
            super().record(key, value, exclude)

        def record_mean(self, key, value, exclude=None):
            seen.add(key)
            super().record_mean(key, value, exclude)

    small = dict(learning_starts=100, batch_size=32, policy_kwargs={"net_arch": [16]}, seed=0)
    safe = dict(initial_policy=cautious_detour_controller)
    for cls, env, kwargs in [
        (LSDPG, "Pendulum-v1", {}),
        (LSDPG, "Pendulum-v1", {"exploration": "optimistic"}),
        (SafeLSDPG, "HazardPointMass-v1", {"cost_limit": 1.0, **safe}),
        (SafeLSDPG, "HazardPointMass-v1", {"cost_limit": 0.0, "certificate": "env", **safe}),
    ]:
        model = cls("MlpPolicy", env, **small, **kwargs)
        model.set_logger(Keys(None, []))
        model.learn(400, callback=SafetyMetricsCallback(csv_path=False), log_interval=1)
    guide = (ROOT / "docs" / "guide.md").read_text()
    ours = {k for k in seen if k.split("/")[0] in ("train", "safety", "lipschitz", "knn")}
    assert len(ours) > 30
    # The callback's own keys are listed by their name under "Logged under `safety/`".
    missing = sorted(k for k in ours if f"`{k}`" not in guide and f"`{k.split('/', 1)[1]}`" not in guide)
    assert not missing, f"logged but not documented in docs/guide.md: {missing}"
    # and the other way: every lipschitz/ key the guide names is one these runs log
    documented = set(re.findall(r"`(lipschitz/\w+)`", guide))
    assert documented and not documented - seen, f"documented but never logged: {sorted(documented - seen)}"


def test_the_documentation_site_builds_without_a_warning(tmp_path):
    """The guide, the design, the results and the API reference (autodoc from the docstrings) as one Sphinx
    site with furo and MyST: ``-W`` turns every warning (a broken link, a malformed docstring) into a failure."""
    result = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(ROOT / "docs"),
         str(tmp_path / "html")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    api = (tmp_path / "html" / "api.html").read_text()
    assert "SafeLSDPG" in api and "certificate" in api and "MarginCertificate" in api and "cost_limit" in api
