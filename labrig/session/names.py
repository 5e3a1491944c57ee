"""The file names of a session folder, in one module that the store, its integrity check and `sessions check`
all import (so none of them imports another just for a name)."""

MANIFEST = "session.json"
MANIFEST_COPY = "session.json.bak"  # a truncated session.json is restored from it (labrig sessions check)
LOCK = ".lock"
JOURNAL = "steps.jsonl"
SPEEDS = "speeds.csv"
PREDICTIONS = "predictions.csv"
