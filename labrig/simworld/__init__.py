"""The simulated bench: a robot with a reality gap, filmed by the sim camera, driven by the 33220A emulator."""
