"""Process-level safety: termination signals, the per-generator host lock, and the liveness of a session's
process. The output-off logic itself lives with the instruments (`labrig.rig.Rig.safe_off`)."""
