"""Benchmarks: `hybridgrasp bench sim|...`; performance targets are checked here, never in tests."""
