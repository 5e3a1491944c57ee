"""Contact regimes of the leg tip; the values double as the sign of the tip velocity."""

from __future__ import annotations

from enum import IntEnum


class Regime(IntEnum):
    """STICK: tip fixed; FORWARD: tip sliding toward +x; BACKWARD: tip sliding toward -x."""

    STICK = 0
    FORWARD = 1
    BACKWARD = -1


#: Colours of the paper's phase portraits: black stick, blue tip forward, red tip backward.
REGIME_COLOURS: dict[Regime, str] = {Regime.STICK: "black", Regime.FORWARD: "blue", Regime.BACKWARD: "red"}

NORMAL_MODES = ("signed", "abs", "unilateral")
