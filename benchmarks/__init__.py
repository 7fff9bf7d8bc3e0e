"""Tooling to measure the cell (not part of the product): helpers shared by the benchmark scripts and the tests."""
