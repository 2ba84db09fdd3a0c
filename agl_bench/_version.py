"""The package version, in a module of its own so that any module can import it without
importing the package's ``__init__`` (which registers the environment and would close an import
loop). Keep it equal to ``pyproject.toml``'s ``version`` (a test compares them)."""

__version__ = "0.1.0"
