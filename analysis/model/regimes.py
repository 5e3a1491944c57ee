"""Contact regimes of the leg tip; the sliding ones' values are the sign of the tip velocity."""

from __future__ import annotations

from enum import IntEnum


class Regime(IntEnum):
    """STICK: tip fixed; FORWARD/BACKWARD: tip sliding toward +x/-x; FLIGHT: tip off the ground (unilateral)."""

    STICK = 0
    FORWARD = 1
    BACKWARD = -1
    FLIGHT = 2


#: Colours of the paper's phase portraits: black stick, blue tip forward, red tip backward (green: flight).
REGIME_COLOURS: dict[Regime, str] = {Regime.STICK: "black", Regime.FORWARD: "blue", Regime.BACKWARD: "red",
                                     Regime.FLIGHT: "green"}
