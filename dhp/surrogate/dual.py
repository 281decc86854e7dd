"""Forward-mode derivatives for batched numpy code: a value and its gradient.

``Dual(val, grad)`` carries ``val`` of shape ``(N,)`` and ``grad`` of shape
``(K, N)``: the derivatives of ``val`` with respect to ``K`` seed variables.
Arithmetic and the few functions the surrogate needs apply the chain rule
exactly, so a function written with them yields its analytic Jacobian (checked
against finite differences in the tests).
"""

from __future__ import annotations

import numpy as np


class Dual:
    __slots__ = ("val", "grad")
    __array_ufunc__ = None  # ndarray (op) Dual defers to Dual's reflected operators

    def __init__(self, val, grad):
        self.val = val
        self.grad = grad

    @staticmethod
    def seeds(columns: np.ndarray) -> list[Dual]:
        """One Dual per column of ``columns`` (N, K), seeded with the identity."""
        n, k = columns.shape
        grads = np.zeros((k, k, n))
        grads[np.arange(k), np.arange(k)] = 1.0  # seed i's gradient: row i of the identity, per car
        return [Dual(columns[:, i], grads[i]) for i in range(k)]

    def _lift(self, other):
        return other if isinstance(other, Dual) else Dual(other, 0.0)

    def __add__(self, other):
        o = self._lift(other)
        return Dual(self.val + o.val, self.grad + o.grad)

    __radd__ = __add__

    def __sub__(self, other):
        o = self._lift(other)
        return Dual(self.val - o.val, self.grad - o.grad)

    def __rsub__(self, other):
        return Dual(other - self.val, -self.grad)

    def __neg__(self):
        return Dual(-self.val, -self.grad)

    def __mul__(self, other):
        if not isinstance(other, Dual):
            return Dual(self.val * other, self.grad * other)
        return Dual(self.val * other.val, self.grad * other.val + other.grad * self.val)

    __rmul__ = __mul__

    def __truediv__(self, other):
        if not isinstance(other, Dual):
            return Dual(self.val / other, self.grad / other)
        inv = 1.0 / other.val
        val = self.val * inv
        return Dual(val, (self.grad - other.grad * val) * inv)

    def __rtruediv__(self, other):
        inv = 1.0 / self.val
        return Dual(other * inv, -self.grad * (other * inv * inv))


# The functions below also take plain arrays (then they are numpy's), so one function
# body serves both the value-only and the value-and-Jacobian paths.


def sin(x):
    if not isinstance(x, Dual):
        return np.sin(x)
    return Dual(np.sin(x.val), x.grad * np.cos(x.val))


def cos(x):
    if not isinstance(x, Dual):
        return np.cos(x)
    return Dual(np.cos(x.val), -x.grad * np.sin(x.val))


def arctan(x):
    if not isinstance(x, Dual):
        return np.arctan(x)
    return Dual(np.arctan(x.val), x.grad / (1.0 + x.val * x.val))


def tanh(x):
    if not isinstance(x, Dual):
        return np.tanh(x)
    t = np.tanh(x.val)
    return Dual(t, x.grad * (1.0 - t * t))


def floor_at(x, low: float):
    """``max(x, low)``: below ``low`` the value is the constant ``low`` (zero gradient)."""
    if not isinstance(x, Dual):
        return np.maximum(x, low)
    above = x.val > low
    return Dual(np.where(above, x.val, low), np.where(above, x.grad, 0.0))


def apply(f, df, x):
    """``f(x)`` for an elementwise ``f`` with known derivative ``df``."""
    if not isinstance(x, Dual):
        return f(x)
    return Dual(f(x.val), x.grad * df(x.val))
