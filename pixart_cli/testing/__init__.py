"""Test helpers shipped with the package (fake devices used by tests and benchmarks)."""
