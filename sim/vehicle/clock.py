"""The plant's simulated clock on the wire: the stamps and the comparison tolerance.

Simulated time starts at 0 when the first message from a peer arrives; every stamp on
the wire (``time_boot_ms``, ``time_usec``) is that clock.
"""

from __future__ import annotations

#: Tolerance when comparing simulated times that are sums/products of float periods.
TIME_EPS_S = 1e-9


def time_boot_ms(t_s: float) -> int:
    return round(t_s * 1000.0)


def time_usec(t_s: float) -> int:
    return round(t_s * 1e6)
