"""Simulated twins of the lab devices, driven by one seeded test model."""
