"""LIFT-DL."""
