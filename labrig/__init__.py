"""labrig: lab instrumentation and data acquisition for vibration-driven milli-bristle-bots."""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

#: Loaded on first use (`labrig.open_session(...)`), so `import labrig` and the CLI stay fast.
_LAZY = {"open_session": "labrig.data", "open_sessions": "labrig.data", "SessionData": "labrig.data",
         "SessionSet": "labrig.data"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'labrig' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])
