"""Simulated instruments reached through the same code path as real ones."""
