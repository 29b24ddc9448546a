"""Simulated hardware that the real client libraries talk to: ``python -m sim ur | mycobot``."""
