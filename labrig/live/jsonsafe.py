"""JSON a browser accepts: NaN and ±Infinity become null (JSON.parse rejects them), everything else passes."""

from __future__ import annotations

import json
import math
from typing import Any


def finite(value: Any) -> Any:
    """`value` with every non-finite float (also inside dicts, lists and tuples) replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(key): finite(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(item) for item in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return finite(value.item())
    return value


def dumps(value: Any) -> str:
    """Compact JSON of `value` that never contains NaN or Infinity (raises if something else slips through)."""
    return json.dumps(finite(value), allow_nan=False, separators=(",", ":"), default=str)
