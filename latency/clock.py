"""The display's vsync clock in integer nanoseconds, computed (no events): vsync n is at
``floor(n * 1e9 / refresh_hz)``, exactly, with the refresh rate held as a fraction."""

from __future__ import annotations

from fractions import Fraction

__all__ = ["VsyncClock"]


class VsyncClock:
    """Vsync times of a display refreshing at ``refresh_hz`` (a :class:`Fraction`, Hz), from t = 0."""

    __slots__ = ("_num", "_den", "period_ns")

    def __init__(self, refresh_hz: Fraction) -> None:
        hz = Fraction(refresh_hz)
        # t_n = floor(n * 1e9 * q / p) for hz = p / q
        self._num = 10**9 * hz.denominator
        self._den = hz.numerator
        self.period_ns = self._num / self._den

    def time(self, n: int) -> int:
        """The time (ns) of vsync ``n``."""
        return n * self._num // self._den

    def index_at_or_after(self, t_ns: int) -> int:
        """The smallest n with ``time(n) >= t_ns``."""
        return -((-t_ns * self._den) // self._num)

    def next(self, t_ns: int) -> int:
        """The first vsync time at or after ``t_ns``."""
        return self.time(self.index_at_or_after(t_ns))
