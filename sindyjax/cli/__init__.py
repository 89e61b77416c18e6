"""The ``sindyjax`` command line."""
