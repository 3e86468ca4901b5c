"""Measurement scripts beside the package (see README.md here); not installed with it."""
