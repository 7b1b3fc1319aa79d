"""The `nearcubic` command line: a thin layer over `fusion`, `ingest` and `replay`."""

__version__ = "0.1.0"
