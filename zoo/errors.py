"""The zoo's user-facing error: the CLI prints its message and exits with status 2."""


class ZooError(Exception):
    """Bad input to the zoo (unknown algorithm, environment or hyperparameter; unusable config)."""


class TrainingFailed(ZooError):
    """Training raised: the model so far was saved as partial; the CLI exits with status 1."""


class MissingEntryError(ZooError):
    """The hyperparameter file has neither an entry for the environment nor a ``default:``."""
