"""User-facing errors: one line that names what is wrong and what was expected."""


class TerrainRiskError(Exception):
    """An error caused by input or configuration, reported without a traceback."""


class ConfigError(TerrainRiskError):
    """A params key that is unknown, missing or of the wrong type."""


class InputError(TerrainRiskError):
    """An input file, bag, topic or table that is missing or malformed."""
