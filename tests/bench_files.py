"""A real-bench TOML (not the sim bench) pointing at a generator on loopback, for the CLI and runner tests."""

from __future__ import annotations

from pathlib import Path

LOOPBACK_BENCH = """
name = "loopback-bench"
[generator]
resource = "{resource}"
timeout_s = {timeout_s}
[amplifier]
gain_v_per_v = 20.0
max_output_v_peak = 200.0
max_current_a_peak = 0.5
input_impedance_ohm = 1e6
[pzt]
capacitance_f = 4.7e-9
[camera]
backend = "folder"
fps = 60.0
width = {width}
height = {height}
px_per_mm = 10.0
watch_dir = "{watch}"
handoff_timeout_s = 20.0
[safety]
max_pzt_volts = 100.0
"""


def loopback_bench(path: Path, resource: str, watch: Path, *, timeout_s: float = 0.4, width: int = 1280,
                   height: int = 720) -> Path:
    """Write the bench file to `path` and return it."""
    path.write_text(LOOPBACK_BENCH.format(resource=resource, watch=watch, timeout_s=timeout_s, width=width,
                                          height=height))
    return path
