"""Reproducing the paper: its figures and numbers beside labrig's, and the sim robots calibrated to its findings."""
