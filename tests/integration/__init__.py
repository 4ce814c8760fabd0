"""Integration tests against real interfaces and tools."""
