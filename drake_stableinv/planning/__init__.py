"""Optimal trajectory planning (thesis Chapter 7) on ``MathematicalProgram``."""
