"""The Python side of a slave's C step (:mod:`tedhr_fmu.fmus.native_steps`): what the FMUs' binary reads.

A mixin of :class:`~tedhr_fmu.fmus._base.TedhrSlave`. The slave keeps two arrays for its lifetime, whose
addresses the binary takes once (:meth:`NativeStepMixin._native_step`): the *table* of the kernel's
arrays, (address, rows, columns) each, and the *cells*: [0] armed, [1] the slave's time, [2] the slack
of its time check (a master's sum of steps may differ from the slave's by rounding), then the
kernel's scalars and the slave's flags. ``time`` and ``_phase`` are properties over the cells, so
every Python path that sets them keeps the C step in step; :meth:`NativeStepMixin._native_bind` rewrites
the table and scalars after anything that may give the slave new arrays (a build, a reset, a restored
state, any step made in Python, e.g. a noise refill).
"""

from __future__ import annotations

import numpy as np


class NativeStepMixin:
    """The C step's table and cells, and the calls the FMUs' binary makes around it."""

    NATIVE: str | None = None
    """The slave's C step in :mod:`~tedhr_fmu.fmus.native_steps` (its name there), None: Python only."""
    NATIVE_LAYOUT = ""
    """What :meth:`_native_args` gives, one letter per argument: v float64 vector, m float64 matrix,
    i int64 vector (the C step's table rows), s a scalar (a cell)."""
    _NATIVE_ROWS, _NATIVE_CELLS = 8, 10
    _TIME_TOL: float  # the slave's (TedhrSlave._TIME_TOL)

    def _init_native(self) -> None:
        self._cells = np.zeros(self._NATIVE_CELLS)
        self._table = np.zeros(3 * self._NATIVE_ROWS, dtype=np.intp)
        self._native_keep: tuple = ()
        self._native_bound = False
        self._native_used = False  # the binary took the C step (_native_step): keep it bound after Python steps
        self._phase_name = "instantiated"

    @property
    def time(self) -> float:
        """The slave's time [s]: a cell the C step reads, and the binary advances after a C step."""
        return float(self._cells[1])

    @time.setter
    def time(self, value: float) -> None:
        self._cells[1] = value

    @property
    def _phase(self) -> str:
        return self._phase_name

    @_phase.setter
    def _phase(self, value: str) -> None:
        # the C step runs only in step mode, with its arrays bound; any other phase takes the Python path,
        # which refuses the call with its message
        self._phase_name = value
        self._cells[0] = 1.0 if value == "step" and self._native_bound else 0.0

    def _native_args(self) -> tuple:
        """The kernel's arguments, arrays and scalars, in the order the C step takes them (NATIVE_LAYOUT)."""
        raise NotImplementedError

    def _native_extra(self) -> tuple[float, ...]:
        """Cells after the kernel's scalars (the controllers' flags)."""
        return ()

    def _native_bind(self) -> None:
        """Write the addresses and sizes of the kernel's arrays and its scalars where the C step reads them.
        Called after everything that may give the slave new arrays or change what the C step checks
        (building, a reset, a restored state, any step made in Python, e.g. a noise refill); an argument
        that is not of the layout leaves the slave on the Python path."""
        self._native_bound = False
        self._native_keep = ()
        if self.NATIVE is not None:
            try:
                args = self._native_args()
            except AttributeError:  # not built yet
                args = None
            if args is not None and len(args) == len(self.NATIVE_LAYOUT):
                self._native_bound = self._fill_native(args)
        self._phase = self._phase_name  # re-arm (or disarm) the C step

    def _fill_native(self, args: tuple) -> bool:
        kinds = {"v": (np.float64, 1), "m": (np.float64, 2), "i": (np.int64, 1)}
        rows, scalars, keep = [], [], []
        for kind, a in zip(self.NATIVE_LAYOUT, args):
            if kind == "s":
                scalars.append(float(a))
                continue
            dtype, ndim = kinds[kind]
            if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.ndim == ndim and a.flags.c_contiguous):
                return False
            rows.append((a.ctypes.data, a.shape[0], a.shape[1] if ndim == 2 else 0))
            keep.append(a)
        cells = scalars + [float(v) for v in self._native_extra()]
        if len(rows) > self._NATIVE_ROWS or 3 + len(cells) > self._NATIVE_CELLS:
            return False
        for i, row in enumerate(rows):
            self._table[3 * i:3 * i + 3] = row
        self._cells[2] = self._TIME_TOL
        self._cells[3:3 + len(cells)] = cells
        self._native_keep = tuple(keep)  # the arrays stay alive while their addresses are in the table
        return True

    def _native_step(self) -> tuple[int, int, int] | None:
        """For the FMUs' binary (fmus/native): (the C step's address, the table's, the cells'), or None
        (no numba, or a slave without a C step): then every doStep is a call of :meth:`_advance`."""
        if self.NATIVE is None:
            return None
        from . import native_steps
        fn = native_steps.address(self.NATIVE)
        if fn is None:
            return None
        self._native_used = True
        self._native_bind()
        return fn, int(self._table.ctypes.data), int(self._cells.ctypes.data)

    def _native_rest(self, code: int, t: float, h: float) -> bool:
        """The end of a step whose C step ran the kernel and returned ``code`` >= NOT_FINITE (native_steps):
        NOT_FINITE, an output is not finite: the error the Python path gives."""
        try:
            self.time = t + h
            self._check_outputs(f"at t = {self.time!r}")
            return True
        except Exception as e:  # noqa: BLE001 - every failure becomes a logged, named FMI error
            raise self._fail(e) from None
        finally:
            self._native_bind()

