"""Hyperparameter files in rl-baselines3-zoo's format, read without evaluating any string.

A file ``hyperparams/<algo>.yml`` maps environment ids (and an optional ``default:`` fallback) to
entries. An entry holds the zoo's own keys (:data:`ZOO_KEYS`) and the algorithm's constructor
arguments; ``policy_kwargs`` and ``normalize`` are real YAML mappings, classes are named by import
path (``module:Name`` or ``module.Name``), and YAML anchors / merge keys (``<<: *base``) work.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import VecNormalize

from lipsafe.common.renamed import REMOVED, RENAMED, SETTINGS_GROUPS
from zoo.errors import MissingEntryError, ZooError
from zoo.registry import AlgoSpec

HYPERPARAMS_DIR = Path(__file__).parent / "hyperparams"

# Keys the zoo consumes itself; every other key is a constructor argument of the algorithm.
ZOO_KEYS = {
    "n_timesteps": "training steps (may be written 1e6)",
    "policy": "policy name (MlpPolicy, MultiInputPolicy, LinearPolicy, ...)",
    "n_envs": "parallel environments",
    "normalize": "true or a mapping of VecNormalize arguments",
    "env_wrapper": "import path of a gymnasium wrapper, or a list of paths / {path: kwargs}",
    "env_kwargs": "mapping passed to gymnasium.make",
    "callback": "import path of an SB3 callback, or a list of paths / {path: kwargs}",
    "noise_type": "normal or ornstein-uhlenbeck (DDPG, TD3)",
    "noise_std": "standard deviation of the action noise (DDPG, TD3)",
}
# Constructor arguments the command line sets, so a config may not.
RUNTIME_ARGUMENTS = {"self", "policy", "env", "_init_setup_model", "tensorboard_log", "verbose", "seed", "device"}

ACTIVATIONS = {
    "relu": th.nn.ReLU,
    "tanh": th.nn.Tanh,
    "elu": th.nn.ELU,
    "leaky_relu": th.nn.LeakyReLU,
    "gelu": th.nn.GELU,
    "silu": th.nn.SiLU,
}
OPTIMIZERS = {"adam": th.optim.Adam, "adamw": th.optim.AdamW, "sgd": th.optim.SGD, "rmsprop": th.optim.RMSprop}
# Short names rl-zoo users write for classes; anything else is an import path.
KNOWN_CLASSES = {
    "HerReplayBuffer": "stable_baselines3:HerReplayBuffer",
    "ReplayBuffer": "stable_baselines3.common.buffers:ReplayBuffer",
    "DictReplayBuffer": "stable_baselines3.common.buffers:DictReplayBuffer",
    "NeighbourReplayBuffer": "lipsafe.common.buffers:NeighbourReplayBuffer",
    "NeighbourDictReplayBuffer": "lipsafe.common.buffers:NeighbourDictReplayBuffer",
    "NeighbourHerReplayBuffer": "lipsafe.common.her:NeighbourHerReplayBuffer",
}
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


@dataclass
class Config:
    """One resolved entry: what ``train`` needs to build the environment and the model."""

    algo: str
    env_id: str
    source: str  # file and entry it came from, for messages
    hyperparams: dict[str, Any]  # the entry after overrides, YAML-safe (written to config.yml)
    n_timesteps: int
    policy: str
    n_envs: int = 1
    normalize: dict[str, Any] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    env_wrappers: list[tuple[type, dict[str, Any]]] = field(default_factory=list)
    callbacks: list[tuple[type, dict[str, Any]]] = field(default_factory=list)
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    noise_type: str | None = None
    noise_std: float = 0.1
    typed: dict[str, Any] = field(default_factory=dict)  # what --hyperparams set: blamed for what it breaks

    def blame(self, message: str) -> str:
        """Where a value named in ``message`` came from: the command line if a typed key is named, else the file."""

        def names(key: str, value: Any) -> bool:  # the key itself, or a key of the mapping typed for it
            inner = list(value) if isinstance(value, dict) else []
            return any(re.search(rf"\b{re.escape(str(name))}\b", message) for name in [key, *inner])

        named = {key: value for key, value in self.typed.items() if names(key, value)}
        if named:
            return "command line (" + ", ".join(f"{key}={value!r}" for key, value in named.items()) + ")"
        return self.source

    def action_noise(self, n_actions: int):
        """The configured action noise (``None`` without ``noise_type``)."""
        if self.noise_type is None:
            return None
        mean, sigma = np.zeros(n_actions), self.noise_std * np.ones(n_actions)
        if self.noise_type == "normal":
            return NormalActionNoise(mean, sigma)
        return OrnsteinUhlenbeckActionNoise(mean, sigma)


def hyperparams_file(algo: str) -> Path:
    return HYPERPARAMS_DIR / f"{algo}.yml"


def read_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML mapping from ``path``, with a clear error when it is missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise ZooError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ZooError(f"config file {path} is not valid YAML: {error}") from error
    if not isinstance(data, dict):
        raise ZooError(f"config file {path} must hold a mapping of environment ids to entries")
    return data


def parse_overrides(pairs: list[str] | None, flag: str = "--hyperparams") -> dict[str, Any]:
    """``--hyperparams key:value ...``; values are YAML (``policy_kwargs:"{net_arch: [64, 64]}"``)."""
    overrides = {}
    for pair in pairs or []:
        key, sep, value = pair.partition(":")
        if not sep or not key:
            raise ZooError(f"{flag} expects key:value pairs, got {pair!r}")
        try:
            overrides[key] = yaml.safe_load(value)
        except yaml.YAMLError as error:
            raise ZooError(f"{flag} {key}: value {value!r} is not valid YAML ({error})") from error
    return overrides


def load_config(
    spec: AlgoSpec, env_id: str, conf_file: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> Config:
    """Resolve the entry of ``env_id`` (or ``default``) for ``spec``, apply ``overrides``, validate. A run's
    own ``<env>/config.yml`` (one entry, not keyed by environment) is read as the entry of ``env_id``."""
    path = Path(conf_file) if conf_file else hyperparams_file(spec.name)
    entries = read_yaml(path)
    if path.name == "config.yml" and path.parent.name == env_id and env_id not in entries:
        entries = {env_id: entries}  # train -i: the run's configuration, as it trained
    if env_id in entries:
        entry_name = env_id
    elif "default" in entries:
        entry_name = "default"
    else:
        known = ", ".join(sorted(k for k in entries if not str(k).startswith(".")))
        raise MissingEntryError(f"{path} has no entry for {env_id} and no `default:` entry; add one (entries: {known})")
    entry = entries[entry_name]
    if not isinstance(entry, dict):
        raise ZooError(f"{path} [{entry_name}] must be a mapping of hyperparameters, got {entry!r}")
    hyperparams = merge_hyperparams(entry, overrides or {})
    source = f"{path} [{entry_name}]"
    try:
        config = build_config(spec, env_id, source, hyperparams)
        config.typed = dict(overrides or {})
        return config
    except ZooError as error:
        if not overrides or not str(error).startswith(source) or not _builds(spec, env_id, source, entry):
            raise
        # The entry alone is valid: the value typed on the command line is what is wrong.
        typed = ", ".join(f"{key}={value!r}" for key, value in overrides.items())
        raise ZooError(f"command line ({typed}){str(error)[len(source) :]}") from None


def merge_hyperparams(entry: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``entry`` with ``overrides`` on top; a settings object given as a mapping on both sides (``shield:
    {coef: 10}`` over ``shield: {tolerance: 0.05}``) merges field by field, as flat keywords did before they
    became fields (``lipsafe.common.renamed``). Anything else (``policy_kwargs`` too, as rl-zoo) is replaced."""
    merged = {**entry, **overrides}
    for key, value in overrides.items():
        if key in SETTINGS_GROUPS and isinstance(value, dict) and isinstance(entry.get(key), dict):
            merged[key] = {**entry[key], **value}
    return merged


def _builds(spec: AlgoSpec, env_id: str, source: str, entry: dict[str, Any]) -> bool:
    try:
        build_config(spec, env_id, source, dict(entry))
    except ZooError:
        return False
    return True


def constructor_defaults(cls: type) -> dict[str, Any]:
    """The keywords ``cls`` takes, with their defaults: its own, and where it forwards ``**kwargs`` to its
    parent (SafeLSDPG to LSDPG), the parent's too."""
    defaults: dict[str, Any] = {}
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters
        for name, p in params.items():
            if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL) and name not in RUNTIME_ARGUMENTS | {"action_noise"}:
                defaults.setdefault(name, p.default)
        if not any(p.kind == p.VAR_KEYWORD for p in params.values()) or klass.__module__.startswith("stable_"):
            break
    defaults.pop("self", None)
    return defaults


def _check_keys(spec: AlgoSpec, source: str, hyperparams: dict[str, Any], accepted: set[str]) -> None:
    for key in hyperparams:
        if key in accepted:
            continue
        if key in RUNTIME_ARGUMENTS:
            raise ZooError(f"{source}: {key!r} is set on the command line, not in a config")
        if key in RENAMED and RENAMED[key][0] in accepted:
            group, field = RENAMED[key]
            raise ZooError(
                f"{source}: {key} is now a field of the {group} settings: write {group}: "
                f"{{{field}: {hyperparams[key]!r}}}"
            )
        if key in REMOVED:
            raise ZooError(f"{source}: {key} was removed, measured no better ({REMOVED[key]}; docs/design.md)")
        if key in ("action_noise", "noise_type", "noise_std") and not spec.uses_action_noise:
            how = f": {spec.exploration}" if spec.exploration else ""
            raise ZooError(f"{source}: {spec.name} takes no action noise ({key!r}){how}")
        close = difflib.get_close_matches(key, accepted, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ZooError(
            f"{source}: unknown hyperparameter {key!r} for {spec.name}{hint} Valid keys: {', '.join(sorted(accepted))}"
        )


def _number(value: Any, default: Any) -> Any:
    """``"1e6"`` (which YAML 1.1 reads as a string) as a number; an int where the default is one."""
    if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
        value = float(value)
    if isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float) and value.is_integer():
        value = int(value)
    return value


# Where a config file may name a class or callable (env_wrapper, callback, initial_policy, ...): a shared
# suite or tuned-hyperparameters file must not be able to name os:system. Extended by --allow-module and
# by the paths typed in --hyperparams; --trust-config lifts it.
ALLOWED_MODULES = ("lipsafe", "stable_baselines3", "sb3_contrib", "gymnasium", "zoo", "torch.nn", "torch.optim")


@dataclass
class ImportPolicy:
    allowed: set[str] = field(default_factory=lambda: set(ALLOWED_MODULES))
    trusted: bool = False
    chosen: set[str] = field(default_factory=set)  # what the user allowed (--allow-module, typed paths)


IMPORTS = ImportPolicy()


def set_import_policy(allow_modules: list[str] | None = None, trust_config: bool = False) -> None:
    """What the command line allows (``--allow-module``, ``--trust-config``), for this process."""
    IMPORTS.allowed = set(ALLOWED_MODULES) | set(allow_modules or ())
    IMPORTS.chosen = set(allow_modules or ())
    IMPORTS.trusted = trust_config


def allow_typed_imports(overrides: dict[str, Any]) -> None:
    """The modules of import paths typed on the command line (``--hyperparams env_wrapper:mypkg.Wrap``):
    what the user typed is not a shared file."""
    for key in ("env_wrapper", "callback", "initial_policy", "replay_buffer_class"):
        values = overrides.get(key)
        for item in values if isinstance(values, list) else [values]:
            if key == "initial_policy" and isinstance(item, dict):  # {policy: module:controller, fit_steps: ...}
                item = item.get("policy")
            path = next(iter(item)) if isinstance(item, dict) and item else item
            if isinstance(path, str):
                module_name = _split_path(KNOWN_CLASSES.get(path, path))[0]
                if module_name:
                    IMPORTS.allowed.add(module_name)
                    IMPORTS.chosen.add(module_name)


def _registered_packages() -> set[str]:
    """Top-level packages whose environments gymnasium has registered (their wrappers may be named)."""
    roots = set()
    for env_spec in gym.registry.values():
        entry = env_spec.entry_point
        if isinstance(entry, str):
            roots.add(entry.partition(":")[0].split(".")[0])
    return roots


def _allowed(module_name: str) -> bool:
    if IMPORTS.trusted:
        return True
    prefixes = IMPORTS.allowed | _registered_packages()
    return any(module_name == p or module_name.startswith(p + ".") for p in prefixes)


def _split_path(path: str) -> tuple[str, str]:
    module_name, sep, attribute = path.partition(":")
    if not sep:
        module_name, _, attribute = path.rpartition(".")
    return module_name, attribute


# Modules whose callables load, import or evaluate something a config names (a pickle, a module given as
# an environment id, a string of code, a shell): an allow-list of *modules* is not one of *callables*, so
# a config naming one of these through an allowed module (``gymnasium:make`` is gymnasium.envs.registration's,
# ``stable_baselines3.common.save_util:load_from_pkl``) is refused unless --trust-config.
LOADER_MODULES = (
    "builtins", "importlib", "pickle", "_pickle", "marshal", "shelve", "dill", "cloudpickle", "joblib", "runpy",
    "code", "codeop", "pydoc", "pkgutil", "zipimport", "ctypes", "os", "posix", "subprocess", "shutil", "pty",
    "sys", "io", "socket", "gymnasium.envs.registration", "stable_baselines3.common.save_util",
    "torch.serialization", "torch.hub", "torch.package", "torch.jit", "torch.utils.cpp_extension", "numpy.lib",
)  # fmt: skip
# What each import-path key must be: rl-zoo's callbacks are SB3 callbacks, its buffers SB3 buffers.
KINDS: dict[str, tuple[str, str]] = {
    "callback": ("stable_baselines3.common.callbacks", "BaseCallback"),
    "replay_buffer_class": ("stable_baselines3.common.buffers", "ReplayBuffer"),
    "env_wrapper": ("gymnasium", "Wrapper"),
}


def _in_modules(module_name: str | None, modules: tuple[str, ...]) -> bool:
    return bool(module_name) and any(module_name == m or module_name.startswith(m + ".") for m in modules)


def check_callable(obj: Any, path: str, what: str, key: str | None = None) -> None:
    """Refuse ``obj`` (named ``path`` in a config) unless it is what ``key`` takes (:data:`KINDS`) and
    nothing that loads or imports on a config's behalf (:data:`LOADER_MODULES`, unless the user allowed its
    module by name: ``--allow-module subprocess``); ``--trust-config`` lifts both.
    A class is judged by its own module; a function also by the module that defines it (``gymnasium:make``
    is ``gymnasium.envs.registration.make``), and functions of the zoo itself are never a config's."""
    if IMPORTS.trusted:
        return
    fix = "name a class of the kind the key takes, or pass --trust-config if you wrote this file yourself"
    if key in KINDS:
        base = getattr(importlib.import_module(KINDS[key][0]), KINDS[key][1])
        if not (isinstance(obj, type) and issubclass(obj, base)):
            raise ZooError(f"{what}: {path!r} is not a {KINDS[key][1]} subclass; {fix}")
    if _in_modules(_split_path(path)[0], tuple(IMPORTS.chosen)):
        return
    defined_in = getattr(obj, "__module__", None)
    zoo_function = not isinstance(obj, type) and _in_modules(defined_in, ("zoo",))  # zoo.cli:main runs a command
    if zoo_function or _in_modules(_split_path(path)[0], LOADER_MODULES) or _in_modules(defined_in, LOADER_MODULES):
        raise ZooError(
            f"{what}: {path!r} (defined in {defined_in}) loads, imports or runs what it is given, which a config "
            f"may not ask for; {fix}"
        )


def import_object(path: str, what: str, key: str | None = None) -> Any:
    """``module:Name`` or ``module.Name`` (or a short name from :data:`KNOWN_CLASSES`), from the allowed
    modules only (:data:`ALLOWED_MODULES`, ``--allow-module``; ``--trust-config``: any), checked by
    :func:`check_callable` (``key``: the config key it is given to)."""
    path = KNOWN_CLASSES.get(path, path)
    module_name, attribute = _split_path(path)
    if not module_name or not attribute:
        raise ZooError(f"{what} must be an import path like 'package.module:Name', got {path!r}")
    if not _allowed(module_name):
        root = module_name.split(".")[0]
        raise ZooError(
            f"{what}: {path!r} is outside the modules a config may name ({', '.join(ALLOWED_MODULES)} and "
            f"registered environment packages); pass --allow-module {root} if you trust it, or --trust-config"
        )
    try:
        obj = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as error:
        raise ZooError(f"{what}: cannot import {path!r} ({error})") from error
    check_callable(obj, path, what, key)
    return obj


def _class_list(value: Any, what: str, key: str) -> list[tuple[type, dict[str, Any]]]:
    """A path, or a list of paths and ``{path: kwargs}`` mappings (rl-zoo's env_wrapper format)."""
    items = value if isinstance(value, list) else [value]
    classes = []
    for item in items:
        if isinstance(item, str):
            classes.append((import_object(item, what, key), {}))
        elif isinstance(item, dict) and len(item) == 1:
            ((path, kwargs),) = item.items()
            if kwargs is not None and not isinstance(kwargs, dict):
                raise ZooError(f"{what}: arguments of {path} must be a mapping, got {kwargs!r}")
            classes.append((import_object(path, what, key), dict(kwargs or {})))
        else:
            raise ZooError(f"{what} entries are import paths or {{path: kwargs}} mappings, got {item!r}")
    return classes


def _policy_kwargs(value: Any, source: str) -> dict[str, Any]:
    if isinstance(value, str):
        raise ZooError(
            f"{source}: policy_kwargs must be a YAML mapping (e.g. `policy_kwargs: {{net_arch: [64, 64]}}`), "
            f"not the string {value!r}: the zoo never evaluates strings"
        )
    if not isinstance(value, dict):
        raise ZooError(f"{source}: policy_kwargs must be a mapping, got {value!r}")
    kwargs = dict(value)
    if isinstance(kwargs.get("activation_fn"), str):
        written = kwargs["activation_fn"]
        name = written.lower().removeprefix("th.").removeprefix("nn.").replace("leakyrelu", "leaky_relu")
        if name not in ACTIVATIONS:
            raise ZooError(f"{source}: activation_fn {written!r} unknown; use one of {sorted(ACTIVATIONS)}")
        kwargs["activation_fn"] = ACTIVATIONS[name]
    if isinstance(kwargs.get("optimizer_class"), str):
        kwargs["optimizer_class"] = _optimizer(kwargs["optimizer_class"], source)
    return kwargs


def _optimizer(name: str, source: str) -> type:
    if name.lower() in OPTIMIZERS:
        return OPTIMIZERS[name.lower()]
    raise ZooError(f"{source}: optimizer {name!r} unknown; use one of {sorted(OPTIMIZERS)}")


def linear_schedule(initial: float):
    """rl-zoo's ``lin_<value>``: the rate decays linearly from ``initial`` to 0 over training."""

    def schedule(progress_remaining: float) -> float:
        return progress_remaining * initial

    return schedule


def build_config(spec: AlgoSpec, env_id: str, source: str, hyperparams: dict[str, Any]) -> Config:
    defaults = constructor_defaults(spec.cls)
    accepted = set(defaults) | set(ZOO_KEYS)
    if not spec.uses_action_noise:
        accepted -= {"noise_type", "noise_std"}
    _check_keys(spec, source, hyperparams, accepted)
    if "n_timesteps" not in hyperparams:
        raise ZooError(f"{source}: n_timesteps is required (or pass -n)")
    n_timesteps = _number(hyperparams["n_timesteps"], 0)
    if not isinstance(n_timesteps, int) or n_timesteps < 1:
        raise ZooError(f"{source}: n_timesteps must be a positive integer, got {hyperparams['n_timesteps']!r}")
    policy = hyperparams.get("policy", "MlpPolicy")
    aliases = getattr(spec.cls, "policy_aliases", {})
    if policy not in aliases:
        raise ZooError(f"{source}: policy {policy!r} unknown for {spec.name}; use one of {sorted(aliases)}")
    config = Config(
        algo=spec.name, env_id=env_id, source=source, hyperparams=hyperparams, n_timesteps=n_timesteps, policy=policy
    )
    n_envs = _number(hyperparams.get("n_envs", 1), 1)
    if not isinstance(n_envs, int) or n_envs < 1:
        raise ZooError(f"{source}: n_envs must be a positive integer, got {n_envs!r}")
    config.n_envs = n_envs
    normalize = hyperparams.get("normalize", False)
    if normalize is True:
        config.normalize = {}
    elif isinstance(normalize, dict):
        accepted = set(inspect.signature(VecNormalize.__init__).parameters) - {"self", "venv"}
        unknown = sorted(set(normalize) - accepted)
        if unknown:
            close = difflib.get_close_matches(unknown[0], accepted, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ZooError(
                f"{source}: normalize: unknown VecNormalize argument {unknown[0]!r}{hint} "
                f"Valid: {', '.join(sorted(accepted))}"
            )
        config.normalize = dict(normalize)
    elif normalize not in (False, None):
        raise ZooError(f"{source}: normalize must be true, false or a mapping of VecNormalize arguments")
    env_kwargs = hyperparams.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ZooError(f"{source}: env_kwargs must be a mapping, got {env_kwargs!r}")
    config.env_kwargs = dict(env_kwargs)
    if hyperparams.get("env_wrapper"):
        config.env_wrappers = _class_list(hyperparams["env_wrapper"], f"{source}: env_wrapper", "env_wrapper")
    if hyperparams.get("callback"):
        config.callbacks = _class_list(hyperparams["callback"], f"{source}: callback", "callback")
    noise_type = hyperparams.get("noise_type")
    if noise_type is not None and noise_type not in ("normal", "ornstein-uhlenbeck"):
        raise ZooError(f"{source}: noise_type must be 'normal' or 'ornstein-uhlenbeck', got {noise_type!r}")
    config.noise_type = noise_type
    config.noise_std = float(_number(hyperparams.get("noise_std", 0.1), 0.0))

    kwargs: dict[str, Any] = {}
    for key, value in hyperparams.items():
        if key in ZOO_KEYS:
            continue
        value = _number(value, defaults[key])
        default = defaults[key]
        numeric_default = isinstance(default, (int, float)) and not isinstance(default, bool)
        if numeric_default and isinstance(value, str) and key != "learning_rate":
            raise ZooError(f"{source}: {key} must be a number (its default is {default!r}), got {value!r}")
        if key == "policy_kwargs":
            value = _policy_kwargs(value, source)
        elif key == "learning_rate" and isinstance(value, str):
            if not value.startswith("lin_") or not _NUMBER.fullmatch(value[4:]):
                raise ZooError(f"{source}: learning_rate must be a number or 'lin_<number>', got {value!r}")
            value = linear_schedule(float(value[4:]))
        elif key == "train_freq" and isinstance(value, list):
            value = tuple(value)
        elif key == "optimizer_class" and isinstance(value, str):
            value = _optimizer(value, source)
        elif key in ("replay_buffer_class", "initial_policy") and isinstance(value, str):
            value = import_object(value, f"{source}: {key}", key)
        elif key == "initial_policy" and isinstance(value, dict) and isinstance(value.get("policy"), str):
            value = {**value, "policy": import_object(value["policy"], f"{source}: initial_policy.policy", key)}
        kwargs[key] = value
    config.model_kwargs = kwargs
    return config
