"""labrig: lab instrumentation and data acquisition for vibration-driven milli-bristle-bots."""

__version__ = "0.1.0"
