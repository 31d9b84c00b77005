"""The package version, in a module of its own so that the modules that save models can import it."""

__version__ = "0.1.0"
