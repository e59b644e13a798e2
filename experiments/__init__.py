"""Benchmark scripts that call armfilter and write JSON and figures."""
