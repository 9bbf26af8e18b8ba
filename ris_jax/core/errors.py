"""The library's one error for a bad configuration value."""


class ConfigError(ValueError):
    """A configuration value is out of its allowed range; the message names the field, the value and what is allowed.

    Raised at construction or validation, before anything is compiled, by every
    config of the library (RIS learners, baselines, grids, sweeps, the store).
    """
