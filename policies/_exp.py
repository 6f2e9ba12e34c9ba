"""Gaussian kernel weights ``exp(-u)``, ``u >= 0``, in a loop that the compiler vectorises.

``math.exp`` compiles to a call into the C library, one value at a time, and it dominates the
kernel regressions of :mod:`policies.clf.kernel`. :func:`exp_neg_inplace` evaluates the same
function with arithmetic only, so LLVM runs it several values per instruction:

    u = k ln 2 - r,  k = round(u / ln 2),  |r| <= ln(2) / 2,
    exp(-u) = 2^-k exp(r),

with ``k ln 2`` in two parts (``LN2_HI`` has enough trailing zero bits for ``k LN2_HI`` to be
exact for every ``k`` used), ``exp(r)`` its Taylor polynomial of degree 13 (truncation error
below ``1e-17`` relative) and ``2^-k`` built from its bits. The result is within 4e-16
(relative) of the exactly rounded ``exp(-u)`` for ``0 <= u <= U_MAX``
(``tests/test_policy_exp.py`` compares it with numpy); ``u`` above :data:`U_MAX` (and
``inf``) gives 0 (``exp(-U_MAX)`` is about ``1e-304``), ``nan`` gives ``nan``.
"""

from __future__ import annotations

import numba
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["U_MAX", "exp_neg_inplace"]

#: Largest argument evaluated (``exp(-U_MAX)`` is still a normal float64).
U_MAX = 700.0
_INV_LN2 = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10


@intrinsic
def _float_from_bits(typingctx, bits):  # pragma: no cover - compiled
    """The float64 whose IEEE 754 bits are the int64 ``bits``."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


# contract: the polynomial's multiply-adds fused (one rounding each instead of two)
@numba.njit(cache=True, fastmath={"contract"})
def exp_neg_inplace(a, n, scale):  # pragma: no cover - compiled
    """``a[i] = exp(-scale a[i])`` for ``i < n`` (``a`` float64, ``scale a[i]`` in
    ``[0, U_MAX]``; above it 0)."""
    for i in range(n):
        v = scale * a[i]
        u = min(v, U_MAX)
        k = int(u * _INV_LN2 + 0.5)
        r = (k * _LN2_HI - u) + k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        a[i] = p * _float_from_bits((1023 - k) << 52) if not v > U_MAX else 0.0
