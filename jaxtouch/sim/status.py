"""Outcome codes of a simulated world, shared by both backends."""

OK = 0
"""Settled: every vertex slower than the threshold for the required chunks."""
UNSTABLE = 1
"""NaN/inf state or MuJoCo's bad-acceleration warning: the integration blew up."""
ESCAPED = 2
"""A vertex left the scene bounds (through the floor, off the edge, or flung upwards)."""
OVERFLOW = 3
"""A contact or constraint buffer overflowed (contacts silently dropped), or C MuJoCo ran out of arena."""
UNSETTLED = 4
"""Still moving at the step limit."""

NAMES = {OK: "ok", UNSTABLE: "unstable", ESCAPED: "escaped", OVERFLOW: "overflow", UNSETTLED: "unsettled"}
