"""Thesis reproductions behind ``drake-stableinv run ROBOT`` (one module per robot)."""
