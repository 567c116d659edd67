"""Compiled (numba) accelerators of the numpy core; optional (extra ``fast``)."""
