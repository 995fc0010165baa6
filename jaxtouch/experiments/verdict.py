"""The rule that turns the paper's numbers and ours into a verdict per claim.

A claim of the paper is a list of *cells* (a number of the paper beside ours) and a list of
*checks* (the claim's direction or ordering, e.g. "learned beats random at every budget").

- A cell agrees when our mean lies within twice our std over seeds of the paper's value
  (of the paper's range, for a range such as "+71% to +80%"). With a single seed there is
  no spread, so the cell agrees only on an exact match: a single-seed number is reported
  as differing, never silently accepted.
- The verdict of a claim:
  - **holds**: every check passes and every cell agrees;
  - **does not hold**: no check passes (the direction or ordering itself fails), or there
    are no checks and no cell agrees;
  - **partly**: anything in between, e.g. the ordering holds but a number differs by more
    than the seeds' spread;
  - **not measured**: no result yet (an experiment that was not run).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

SPREAD_FACTOR = 2.0
"""A cell agrees when |ours - paper| <= SPREAD_FACTOR * std over seeds (about a 95% band)."""

HOLDS, PARTLY, FAILS, UNMEASURED = "holds", "partly", "does not hold", "not measured"


@dataclasses.dataclass(frozen=True)
class Cell:
    """One number of the paper beside ours."""

    label: str
    """What the number is, e.g. 'cloth K=10 vs GPIS'."""
    paper: tuple[float, float]
    """The paper's value as an interval (lo, hi); lo == hi for a single number."""
    ours: float | None
    """Our mean over seeds (None: not measured)."""
    std: float | None
    """Our sample std over seeds."""
    seeds: int
    """Number of seeds behind `ours`."""

    @property
    def measured(self) -> bool:
        return self.ours is not None and math.isfinite(self.ours)

    @property
    def distance(self) -> float | None:
        """How far our mean lies outside the paper's interval (0 inside it)."""
        if not self.measured:
            return None
        lo, hi = self.paper
        return max(lo - self.ours, self.ours - hi, 0.0)

    @property
    def tolerance(self) -> float:
        return SPREAD_FACTOR * (self.std or 0.0) if self.seeds > 1 else 0.0

    @property
    def agrees(self) -> bool | None:
        if not self.measured:
            return None
        return self.distance <= self.tolerance + 1e-9


@dataclasses.dataclass(frozen=True)
class Check:
    """A direction or ordering the claim states, evaluated on our numbers."""

    description: str
    passed: bool | None
    """None when the numbers it needs were not measured."""


@dataclasses.dataclass(frozen=True)
class Claim:
    """One claim of the paper, with our numbers and its verdict."""

    id: str
    """Stable identifier, e.g. 'table1-cloth-gpis'."""
    section: str
    """Report section the claim belongs to."""
    statement: str
    """The paper's claim, in its words."""
    title: str = ""
    """A short name for the summary table (the statement when empty)."""
    cells: tuple[Cell, ...] = ()
    checks: tuple[Check, ...] = ()
    note: str = ""
    """How we measured it, where that needs saying (e.g. which policy a statement means)."""

    @property
    def verdict(self) -> str:
        return verdict(self.cells, self.checks)

    @property
    def differing_cells(self) -> list[Cell]:
        return [c for c in self.cells if c.agrees is False]


def verdict(cells: Sequence[Cell], checks: Sequence[Check]) -> str:
    """The verdict of a claim under the rule of the module docstring."""
    measured_cells = [c for c in cells if c.measured]
    measured_checks = [c for c in checks if c.passed is not None]
    if not measured_cells and not measured_checks:
        return UNMEASURED
    checks_pass = [c.passed for c in measured_checks]
    cells_agree = [bool(c.agrees) for c in measured_cells]
    complete = len(measured_cells) == len(cells) and len(measured_checks) == len(checks)
    if all(checks_pass) and all(cells_agree) and complete:
        return HOLDS
    if measured_checks and not any(checks_pass):
        return FAILS
    if not measured_checks and not any(cells_agree):
        return FAILS
    return PARTLY


def all_of(values) -> bool | None:
    """True if every value is true; None if any is None (not measured)."""
    values = list(values)
    if not values or any(v is None for v in values):
        return None
    return all(bool(v) for v in values)
