"""Test and benchmark harnesses: scene makers, isolated-GL helpers and the pytest plugin.

Nothing in the library imports this subpackage; the test suite, render tests and benchmarks do.
"""
