"""Registers the io fixtures (defined in :mod:`io_fixtures`)."""

from io_fixtures import make_bag, video_file  # noqa: F401
