"""The package version (one source: the top-level package and the caches that key on it)."""

__version__ = "0.1.0"
