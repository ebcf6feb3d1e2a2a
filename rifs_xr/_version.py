"""The package version, in a module of its own so that modules can record it without importing the package."""

__version__ = "0.3.1"
