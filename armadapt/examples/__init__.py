"""Runnable examples that ship with the package: ``python -m armadapt.examples.control_loop``."""
