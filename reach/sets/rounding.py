"""The rounding constants of the sound steps, in one place.

Every sound computation in float64 pads its results outward so that the exact value lies
inside whatever the rounding of the operations did:

* :data:`REL` = 1e-12: relative pad on a sum of a few dozen rounded terms. Each correctly
  rounded operation errs by at most 2**-53 relative; 1e-12 is ~4500 such errors, far more than
  the chains of operations it covers (Taylor terms, products with small matrices).
* :data:`TINY` = 1e-300: absolute floor, so a pad on a value that rounds to 0 (or a denormal)
  is still strictly positive.
* :data:`U2` = 2**-52: twice the unit roundoff, the per-term factor of the classic bound
  |fl(Σ|a_i|) - Σ|a_i|| <= (n + 2)·U2·Σ|a_i| used for zonotope radii.

Pure constants (no imports), so sets, systems and algorithms may all use them.
"""
from __future__ import annotations

__all__ = ["REL", "TINY", "U2"]

REL = 1e-12
TINY = 1e-300
U2 = 2.0 ** -52
