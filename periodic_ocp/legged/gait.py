"""The gait a legged spec starts from: a named footfall pattern, or a phase per contact point
(:class:`Gait`, the ``gait`` field of :class:`.spec.LeggedSpec`). :mod:`.gait_start` turns it
into the ring's start.

A stride is one full cycle of every foot. Each leg's foot is on the ground (its stance) for the
share ``duty`` of the stride from its phase on, then swings forward. A ring with a mirror
closure is half a stride (the legs swapped after it), so each foot's mirror image must be half
a stride behind it; a ring with the identity closure is one stride.
"""

from __future__ import annotations

import dataclasses
import math
from numbers import Real
from typing import Mapping, Optional

from ..errors import InputError

# Phases (share of the stride at which each leg's stance begins), by the leg's place: "LF" left
# front, "RF", "LH" left hind, "RH"; "L" and "R" for a biped; "A" for a single leg. Duty
# factors from the gaits' usual ranges (Alexander 1984, "The gaits of bipedal and
# quadrupedal animals"): a walk keeps three feet down (0.75) or two for a biped (0.6); a run
# and the quadrupeds' two-beat gaits at about half or under.
QUADRUPED_PATTERNS = {
    "trot": ({"LF": 0.0, "RH": 0.0, "RF": 0.5, "LH": 0.5}, 0.5),
    "pace": ({"LF": 0.0, "LH": 0.0, "RF": 0.5, "RH": 0.5}, 0.5),
    "bound": ({"LF": 0.0, "RF": 0.0, "LH": 0.5, "RH": 0.5}, 0.5),
    "pronk": ({"LF": 0.0, "RF": 0.0, "LH": 0.0, "RH": 0.0}, 0.5),
    "walk": ({"LH": 0.0, "LF": 0.25, "RH": 0.5, "RF": 0.75}, 0.75),
}
BIPED_PATTERNS = {
    "walk": ({"L": 0.0, "R": 0.5}, 0.6),
    "run": ({"L": 0.0, "R": 0.5}, 0.4),
}
MONOPOD_PATTERNS = {"hop": ({"A": 0.0}, 0.5)}
PATTERNS = {4: QUADRUPED_PATTERNS, 2: BIPED_PATTERNS, 1: MONOPOD_PATTERNS}
# the pattern of a spec that names none, by its number of legs
DEFAULT_PATTERN = {4: "trot", 2: "walk", 1: "hop"}
STAND = "stand"


def _share(field: str, value, lo_open: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise InputError(field, f"must be a finite number, got {value!r}")
    value = float(value)
    if not (0.0 < value < 1.0 if lo_open else 0.0 <= value < 1.0):
        raise InputError(field, f"must be in {'(0' if lo_open else '[0'}, 1), got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class Gait:
    """The footfall pattern of the start.

    Fields:
        pattern: ``"trot"``, ``"pace"``, ``"bound"``, ``"pronk"`` or ``"walk"`` for four legs;
            ``"walk"`` or ``"run"`` for two; ``"hop"`` for one; ``"stand"``: standing still in the
            pose ``standing``, moving at the target speed. None: the trot, the walk or the hop by
            the number of legs (a leg: a chain of joints below the base that carries contact points).
        phases: ``{contact name: phase}`` in [0, 1) of the stride, for any other pattern (or to
            override one); a contact not named takes the phase of a contact on its leg.
        duty: the stance's share of the stride, in (0, 1) (None: the pattern's).
        lift: the swing foot's highest point above its standing height (m; None: 15 % of the
            leg length).
    """

    pattern: Optional[str] = None
    phases: Mapping[str, float] = dataclasses.field(default_factory=dict)
    duty: Optional[float] = None
    lift: Optional[float] = None

    def __post_init__(self):
        known = sorted({STAND} | {p for table in PATTERNS.values() for p in table})
        if self.pattern is not None and self.pattern not in known:
            raise InputError("gait.pattern", f"must be one of {known} or None, got {self.pattern!r}")
        if not isinstance(self.phases, Mapping):
            raise InputError("gait.phases", f"must be {{contact name: phase}}, got {self.phases!r}")
        for name, phase in self.phases.items():
            _share(f"gait.phases[{name!r}]", phase, lo_open=False)
        object.__setattr__(self, "phases", {k: float(v) for k, v in self.phases.items()})
        if self.duty is not None:
            object.__setattr__(self, "duty", _share("gait.duty", self.duty, lo_open=True))
        if self.lift is not None:
            lift = self.lift
            if isinstance(lift, bool) or not isinstance(lift, Real) or not math.isfinite(lift) or lift < 0:
                raise InputError("gait.lift", f"must be a finite number >= 0 (m), got {lift!r}")
            object.__setattr__(self, "lift", float(lift))
