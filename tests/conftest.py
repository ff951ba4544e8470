import pytest
import torch as th

# Two torch threads collapse when anything else runs on a 2-core machine; tests use one.
th.set_num_threads(1)


@pytest.fixture(autouse=True, scope="session")
def _sb3_scratch_folders_under_pytest(tmp_path_factory):
    """stable-baselines3's own classes make a ``SB3-<date>`` folder per learn() without tensorboard_log:
    under the tests, inside pytest's temporary tree instead of the system's temporary directory."""
    import os

    previous = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))
    yield
    if previous is None:
        os.environ.pop("SB3_LOGDIR", None)
    else:
        os.environ["SB3_LOGDIR"] = previous


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(0)


class RandomDrawGuard:
    """Makes every random draw inside a model's acting path fail: gymnasium's ``Space.sample``, numpy's
    global generator and torch's random functions and in-place samplers raise while the guarded method
    runs. Training (minibatch draws, TD3's target noise) is left alone. :attr:`calls` counts the guarded
    calls, so a test can check the guard saw the actions it vouches for."""

    NUMPY = ("rand", "randn", "random", "random_sample", "uniform", "normal", "randint", "choice",
             "standard_normal", "permutation", "shuffle", "binomial", "poisson")  # fmt: skip
    TORCH = ("rand", "randn", "randint", "normal", "bernoulli", "multinomial", "randperm", "rand_like",
             "randn_like", "randint_like", "poisson")  # fmt: skip
    TENSOR = ("normal_", "uniform_", "bernoulli_", "random_", "exponential_", "cauchy_", "log_normal_", "geometric_")
    # The methods that choose an executed action: LSDPG's (and every off-policy SB3 class's), DPO's.
    ACTING = ("_sample_action", "_act")

    def __init__(self, monkeypatch):
        import numpy as np
        from gymnasium import spaces

        self.monkeypatch = monkeypatch
        self.acting = False
        self.calls = 0
        for cls in (spaces.Space, spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Dict):
            if "sample" in cls.__dict__:
                self._forbid(cls, "sample", f"{cls.__name__}.sample")
        for name in self.NUMPY:
            self._forbid(np.random, name, f"np.random.{name}")
        for name in self.TORCH:
            self._forbid(th, name, f"torch.{name}")
        for name in self.TENSOR:
            self._forbid(th.Tensor, name, f"Tensor.{name}")

    def _forbid(self, owner, name: str, label: str) -> None:
        original = getattr(owner, name)

        def draw(*args, **kwargs):
            if self.acting:
                raise AssertionError(f"a random draw ({label}) chose an executed action")
            return original(*args, **kwargs)

        self.monkeypatch.setattr(owner, name, draw)

    def __call__(self, target):
        """Guard ``target``'s acting method (a model, or a class: every instance); returns ``target``.

        The method is patched on the class (an instance attribute would be pickled by ``save``); for a
        model, only that model's calls are guarded."""
        cls = target if isinstance(target, type) else type(target)
        name = next(n for n in self.ACTING if hasattr(cls, n))
        original = getattr(cls, name)
        guard = self

        def acting(model, *args, **kwargs):
            if cls is not target and model is not target:
                return original(model, *args, **kwargs)
            guard.acting, guard.calls = True, guard.calls + 1
            try:
                return original(model, *args, **kwargs)
            finally:
                guard.acting = False

        self.monkeypatch.setattr(cls, name, acting)
        return target


@pytest.fixture
def no_random_actions(monkeypatch):
    """``no_random_actions(model)``: the model's acting path may not draw a random number (see
    :class:`RandomDrawGuard`); ``no_random_actions.calls`` counts the guarded action choices."""
    return RandomDrawGuard(monkeypatch)
