"""Integration tests on real SocketCAN (vcan0) with can-utils (marker vcan)."""
