"""CasADi Functions called on numpy arrays through their buffers.

Calling a ``casadi.Function`` on numpy arrays converts each one to a ``DM`` and each result
back: about 0.3 ms per 8,000 entries (the valet NLPs' parameter vector), where the evaluation
itself may take 30 us; an NLP solve's eight inputs and six outputs cost a warm re-plan about
1.3 ms, and the tracker's sweeps cost more in conversions than in evaluation. A :class:`Call`
hands the arrays' memory to the function's buffer (``Function.buffer``) instead: no
conversion, the same values. One buffer per thread, as a buffer holds the function's working
memory (and a solver's statistics: :meth:`Call.stats`).
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np


class Call:
    """``function`` evaluated on numpy arrays.

    ``call(*args)`` / ``call.named(**args)`` return the outputs as flat float arrays of their
    column-major entries (a sparse output's structural zeros are zeros); ``call.shaped(*args)``
    returns them in their ``(rows, columns)`` shapes. A matrix argument is read by row and
    column, a vector as a column (or as the row the input is), and an argument broadcasts to
    the input's shape by numpy's rules (a scalar to every entry, a column to every column); a
    sparse input takes its non-zeros. An argument that does not fit raises ``RuntimeError``,
    as in CasADi's own calls (whose rules differ in corners: it also takes an empty argument
    as zeros, and refuses a row broadcast to a matrix)."""

    def __init__(self, function: ca.Function, check: bool = True) -> None:
        """``check``: raise when the evaluation reports a failure, as CasADi's call of a
        function does; False for a solver whose failures its statistics tell (``nlpsol`` with
        ``error_on_fail`` off returns its last iterate and status)."""
        self.function = function
        self.check = check
        n_in, n_out = function.n_in(), function.n_out()
        self._names_in, self._names_out = function.name_in(), function.name_out()
        self._shapes_in = [function.size_in(i) for i in range(n_in)]
        self._shapes_out = [function.size_out(i) for i in range(n_out)]
        self._nnz_out = [function.nnz_out(i) for i in range(n_out)]
        # the entries of the dense array that a sparse input / output holds (None: all)
        self._picks_in = [_nonzeros(function.sparsity_in(i)) for i in range(n_in)]
        self._picks_out = [_nonzeros(function.sparsity_out(i)) for i in range(n_out)]
        self._defaults = [function.default_in(i) for i in range(n_in)]
        self._local = threading.local()

    def __call__(self, *args) -> list[np.ndarray]:
        """The outputs (flat) at ``args``, one per input in order."""
        if len(args) != len(self._shapes_in):
            raise RuntimeError(
                f"{self.function.name()} takes {len(self._shapes_in)} inputs, got {len(args)}"
            )
        buffer, evaluate = self._buffer()
        inputs = []  # kept alive until the evaluation has read them
        for i, (arg, pick) in enumerate(zip(args, self._picks_in, strict=True)):
            values = self._entries(i, arg)
            if pick is not None:
                values = np.ascontiguousarray(values[pick])
            inputs.append(values)
            buffer.set_arg(i, memoryview(values))
        held = [np.empty(nnz) for nnz in self._nnz_out]
        for i, values in enumerate(held):
            buffer.set_res(i, memoryview(values))
        evaluate()
        if self.check and buffer.ret():
            raise RuntimeError(f"Error in Function::call for '{self.function.name()}': failed")
        outputs = []
        for values, (rows, cols), pick in zip(held, self._shapes_out, self._picks_out, strict=True):
            if pick is not None:
                dense = np.zeros(rows * cols)
                dense[pick] = values
                values = dense
            outputs.append(values)
        return outputs

    def shaped(self, *args) -> list[np.ndarray]:
        """The outputs at ``args`` in their ``(rows, columns)`` shapes."""
        return [
            values.reshape(shape, order="F")
            for values, shape in zip(self(*args), self._shapes_out, strict=True)
        ]

    def named(self, **args) -> dict[str, np.ndarray]:
        """The outputs (flat) by name at the inputs given by name (the others at their
        defaults)."""
        unknown = set(args) - set(self._names_in)
        if unknown:
            raise RuntimeError(f"{self.function.name()} has no input {sorted(unknown)[0]!r}")
        values = [
            args.get(name, default)
            for name, default in zip(self._names_in, self._defaults, strict=True)
        ]
        return dict(zip(self._names_out, self(*values), strict=True))

    def stats(self) -> dict:
        """The statistics of this thread's last evaluation (a solver's iterations, status)."""
        return self._buffer()[0].stats()

    def _entries(self, i: int, arg) -> np.ndarray:
        """Argument ``i`` as the column-major floats of its input's shape."""
        shape = self._shapes_in[i]
        values = np.asarray(arg, dtype=float)
        if values.ndim == 1:  # a vector: the input's column, or its row
            values = (
                values[None, :] if shape[0] == 1 and values.size == shape[1] else values[:, None]
            )
        if values.shape != shape:
            try:
                values = np.broadcast_to(values, shape)
            except ValueError:
                raise RuntimeError(
                    f"Error in Function::call for '{self.function.name()}': input "
                    f"{self._names_in[i]} has shape {values.shape}, expected {shape}"
                ) from None
        return np.ascontiguousarray(values.ravel(order="F"))

    def _buffer(self):
        """This thread's ``(buffer, evaluate)`` of the function."""
        pair = getattr(self._local, "pair", None)
        if pair is None:
            pair = self._local.pair = self.function.buffer()
        return pair

    def __getstate__(self) -> dict:
        """Pickled without the buffers (they are per process and thread)."""
        return {"function": self.function, "check": self.check}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["function"], state["check"])


class Mapped:
    """:class:`Call` s of ``function`` over ``n`` samples, mapped (``map``) or accumulated
    (``mapaccum``), made once per kind and length; pickled without them (a run's lengths
    pickle to megabytes)."""

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self._calls: dict[tuple[str, int], Call] = {}

    def __call__(self, kind: str, n: int) -> Call:
        """The call of ``function`` mapped (``kind`` "map") or accumulated ("mapaccum") over
        ``n`` samples."""
        if (kind, n) not in self._calls:
            make = {"map": self.function.map, "mapaccum": self.function.mapaccum}[kind]
            self._calls[(kind, n)] = Call(make(n))
        return self._calls[(kind, n)]

    def __len__(self) -> int:
        """How many calls are made."""
        return len(self._calls)

    def __getstate__(self) -> dict:
        return {"function": self.function}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["function"])


def _nonzeros(sparsity: ca.Sparsity) -> np.ndarray | None:
    """The column-major positions of ``sparsity``'s non-zeros; None when it is dense."""
    return None if sparsity.is_dense() else np.asarray(sparsity.find(), dtype=int)
