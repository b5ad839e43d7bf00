"""The floating-point options of the simulation kernel (``core._kernel``), shared with the phases
that it calls without inlining them, so that their arithmetic is compiled under the same rules.

``error_model="numpy"``: divisions need no Python ``ZeroDivisionError`` checks (non-finite
states are caught by the kernel's status check instead). ``fastmath``: only the flags that keep
IEEE semantics for NaN/inf (the status check needs them) and the order of every sum
(``reassoc`` is off): fused multiply-adds, reciprocal multiplication, no signed zeros.
"""

from __future__ import annotations

__all__ = ["KERNEL_FP"]

#: ``nb.njit(**KERNEL_FP)``: the kernel's floating-point options.
KERNEL_FP = {"error_model": "numpy", "fastmath": {"contract", "arcp", "nsz"}}
