"""Registers the io fixtures (defined in :mod:`io_fixtures`)."""

from tests.support.io_fixtures import make_bag, video_file  # noqa: F401
