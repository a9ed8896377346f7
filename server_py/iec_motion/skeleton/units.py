"""File units: which unit makes a standing height a plausible person."""

from __future__ import annotations

import numpy as np

#: CMU FAQ: multiply by (1.0/0.45) * 2.54 / 100 to get metres.
CMU_UNIT_METRES = (1.0 / 0.45) * 2.54 / 100.0
#: The units a file may be in, metres per unit, in the order guess_unit tries them.
UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "cmu": CMU_UNIT_METRES,
    "inch": 0.0254,
}
#: Standing heights (metres, median over the frames of a motion, so knees bent and head
#: tilted: CMU's adult subjects read 1.35-1.5 m in CMU units) that make an adult ...
ADULT_BAND_M = (1.3, 2.1)
#: ... and, in a metric unit only, a child or a performer who mostly crouches.
LOW_BAND_M = (0.6, 1.3)
METRIC_UNITS = ("m", "cm", "mm")
#: Height assumed when no unit gives a plausible person.
NOMINAL_HEIGHT_M = 1.7


def guess_unit(height: float) -> tuple[str, float, str]:
    """(unit, metres per unit, reason) for a standing height in file units.

    1. The unit that puts the height in the adult band (ADULT_BAND_M; the units are at
       least 2.2x apart and the band is narrower, so at most one can);
    2. else a metric unit (m, cm, mm) that puts it in the low band (LOW_BAND_M: a child,
       or a performer who mostly crouches, sits or lies): a 95 cm child in cm stays a
       child, while 45 units that would be a 1.14 m child only in inches are not read
       as inches;
    3. else no unit fits: scaled to a nominal 1.7 m person.
    """
    if not (np.isfinite(height) and height > 0):
        return "m", 1.0, "the skeleton has no height; assumed metres"
    lo, hi = ADULT_BAND_M
    for unit, f in UNITS.items():
        if lo <= height * f <= hi:
            return (
                unit,
                f,
                f"standing height {height:.4g} file units is {height * f:.2f} m in {unit}: "
                "an adult",
            )
    lo, hi = LOW_BAND_M
    for unit in METRIC_UNITS:
        f = UNITS[unit]
        if lo <= height * f < hi:
            return (
                unit,
                f,
                f"standing height {height:.4g} file units is {height * f:.2f} m in {unit}: "
                "no unit makes an adult, so a child (or a crouching performer) in a metric unit",
            )
    return (
        "unknown",
        NOMINAL_HEIGHT_M / height,
        f"standing height {height:.4g} file units is no plausible person in m, cm, mm, "
        f"CMU units or inches; scaled to a nominal {NOMINAL_HEIGHT_M} m",
    )
