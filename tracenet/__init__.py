"""TraceNet command-line interface (the top of the dependency graph)."""
__version__ = "0.1.0"
