"""Benchmarks behind ``prs3 bench``: each prints medians and p99 measured on this machine."""

from server.bench._stats import Stats, time_calls

__all__ = ["Stats", "time_calls"]
