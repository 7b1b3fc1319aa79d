"""Smoother subpackage."""
