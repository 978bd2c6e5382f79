"""Fast calls of CasADi functions from numpy.

Calling a :class:`casadi.Function` the ordinary way converts every argument to a
``DM`` and back, which costs 10-20 us per call even for a four-state model. The
:meth:`casadi.Function.buffer` interface evaluates into preallocated numpy arrays
for a fraction of a microsecond. :class:`BufferedFunction` wraps that interface so
the hot paths of the package (env stepping, RTI preparation, policy rollouts) can
use it safely.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

__all__ = ["BufferedFunction"]


class BufferedFunction:
    """A CasADi function evaluated through preallocated, column-major numpy buffers.

    Args:
        fun: any :class:`casadi.Function` with dense inputs and outputs.

    Inputs are copied into the buffers (so callers may pass any array-like of the
    right size); outputs are returned as *views* of internal buffers that the next
    call overwrites — copy them if you keep them.

    Example:
        >>> import casadi as ca
        >>> x = ca.SX.sym("x", 2)
        >>> f = BufferedFunction(ca.Function("f", [x], [2 * x]))
        >>> f([1.0, 2.0])[0].tolist()
        [2.0, 4.0]
    """

    def __init__(self, fun: ca.Function) -> None:
        self.fun = fun
        self._buf, self._trigger = fun.buffer()
        self.args: list[np.ndarray] = []
        self.res: list[np.ndarray] = []
        for i in range(fun.n_in()):
            arr = _alloc(fun.sparsity_in(i).shape)
            self.args.append(arr)
            self._buf.set_arg(i, memoryview(arr.reshape(-1, order="F")))
        for i in range(fun.n_out()):
            sp = fun.sparsity_out(i)
            if not sp.is_dense():
                raise ValueError(
                    f"BufferedFunction needs dense outputs; output {i} of {fun.name()!r} is sparse"
                )
            arr = _alloc(sp.shape)
            self.res.append(arr)
            self._buf.set_res(i, memoryview(arr.reshape(-1, order="F")))
        # Flat views (shared memory) to copy inputs in without reallocating.
        self._flat_args = [a.reshape(-1, order="F") for a in self.args]

    def __call__(self, *args: Sequence[float] | np.ndarray) -> list[np.ndarray]:
        """Evaluate; each argument is copied into its buffer (column-major order)."""
        for dst, src in zip(self._flat_args, args, strict=True):
            dst[:] = np.ravel(src, order="F")
        self._trigger()
        return self.res

    def eval(self) -> list[np.ndarray]:
        """Evaluate with whatever the argument buffers :attr:`args` already hold."""
        self._trigger()
        return self.res


def _alloc(shape: tuple[int, int]) -> np.ndarray:
    """Column vectors become 1-D arrays, matrices Fortran-ordered 2-D arrays."""
    rows, cols = shape
    if cols == 1:
        return np.zeros(rows)
    return np.zeros((rows, cols), order="F")
