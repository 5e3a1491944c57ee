"""Starting each recording on the generator's trigger (`camera.start_on = "sync"`).

The 33220A is put in triggered burst mode with an infinite count and a BUS trigger, with its rear Trig Out
enabled: after `OUTP ON` the output carries nothing until `*TRG`, which starts the drive and pulses Trig Out.
A camera wired to Trig Out (its trigger line) starts its first frame the settle time after that pulse.
This module speaks SCPI through the driver's checked connection; once the driver has burst methods, the two
functions below are the only place to switch over.
"""

from __future__ import annotations

from labrig.drivers.agilent33220a import Agilent33220A

#: BUS trigger first (an infinite count with the default IMMediate trigger is a settings conflict), triggered
#: burst, infinite cycles, rear Trig Out on. APPLy resets burst mode, so this is sent every step.
SYNC_SETUP = ("TRIG:SOUR BUS", "BURS:MODE TRIG", "BURS:NCYC INF", "OUTP:TRIG ON", "BURS:STAT ON")


def prepare_sync(generator: Agilent33220A) -> None:
    """Set the generator to start the drive on a bus trigger (output still off); every command is checked."""
    for command in SYNC_SETUP:
        generator.connection.write(command)


def fire_trigger(generator: Agilent33220A) -> None:
    """`*TRG`: the drive starts and Trig Out pulses."""
    generator.connection.write("*TRG")
