"""Instrument and camera drivers, and their simulated counterparts. Knows nothing of analysis."""
