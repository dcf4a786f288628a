"""Error-free transformations for double-word (``hi + lo``) arithmetic.

Used to integrate a joint state over many decision steps without drift: a sum
or a product of two floats is split into its rounded value and its exact
rounding error (Knuth's TwoSum; Dekker's TwoProduct on halves split by a bit mask), so
a pair ``hi + lo`` carries about twice the working precision. Elementwise and
branch-free over arrays of one float dtype. They rely on IEEE rounding
without reassociation, which XLA keeps; ``tests/test_kinematics.py`` checks
them against exact rational arithmetic on the CPU backend.
"""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["two_sum", "two_prod", "high_half"]


def two_sum(a, b):
    """``(s, e)`` with ``s = fl(a + b)`` and ``s + e == a + b`` exactly."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


# Low mantissa bits cleared by the split: the high half keeps 12 of float32's
# 24 significant bits (26 of float64's 53), so each partial product of two
# halves is exact (float64's lo * lo may round, by 2^-106 of the product).
_SPLIT = {np.dtype(np.float32): (np.uint32, 12), np.dtype(np.float64): (np.uint64, 27)}


def _split(a):
    """``a = hi + lo`` exactly, ``hi`` being ``a`` with its low mantissa bits cleared.

    A bit mask rather than Veltkamp's ``c - (c - a)`` with ``c = (2^s + 1) a``:
    compilers contract that into a fused multiply-add (XLA does on the CPU and
    the GPU), which breaks the split; masking involves no rounding at all.
    """
    uint, bits = _SPLIT[np.dtype(a.dtype)]
    mask = np.array(~((1 << bits) - 1) & np.iinfo(uint).max, uint)
    hi = jax.lax.bitcast_convert_type(jax.lax.bitcast_convert_type(a, uint) & mask, a.dtype)
    return hi, a - hi


def high_half(a):
    """``a`` with its low mantissa bits cleared (see :data:`_SPLIT`)."""
    return _split(a)[0]


def two_prod(a, b):
    """``(p, e)`` with ``p + e == a b`` to within ``eps^2 |a b|``, ``|e| <= ulp(p)``.

    ``a`` and ``b`` are arrays of the same float dtype (float32 or float64),
    finite and far from overflow and underflow: any joint quantity in SI
    units. Built only from sums of *exact* partial products of the halves
    (Dekker's idea), so whether a compiler contracts a product and a sum into
    a fused multiply-add changes nothing: XLA does so on the CPU and the GPU,
    which breaks the textbook ``e = fma-free(a b - fl(a b))`` form.
    """
    ah, al = _split(a)
    bh, bl = _split(b)
    cross, cross_err = two_sum(ah * bl, al * bh)
    p, err = two_sum(ah * bh, cross)
    return p, err + (cross_err + al * bl)
