"""terrainrisk: self-supervised traversability risk from recorded drives."""

__version__ = "0.1.0"
