"""Helpers shared by several test modules (synthetic windows, bag fixtures and rewriters)."""
