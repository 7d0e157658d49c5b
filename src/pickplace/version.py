"""The package's version: the one place it is written (pyproject.toml reads it from here).

A bottom-layer module, so any layer may import it; a literal, not importlib.metadata, which
costs every command about 20 ms of imports.
"""

__version__ = "0.2.0"
