"""The FMU state of a TedHR slave: get/set/serialise everything that evolves, as data, never pickle
(:class:`FmuStateMixin`, a part of :class:`~tedhr_fmu.fmus._base.TedhrSlave`; see its module doc)."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import fmu_state
from .errors import FmuError


class FmuStateMixin:
    """fmi2Get/Set/SerializeFMUstate of a slave (mixed into TedhrSlave)."""

    def _core_state(self) -> dict[str, Any]:
        """The evolving part of each core object (the rest follows from the parameters)."""
        return {k: (obj.get_state() if hasattr(obj, "get_state") else None) for k, obj in self._core.items()}

    def _set_core_state(self, states: dict[str, Any]) -> None:
        for k, obj in self._core.items():
            if hasattr(obj, "set_state"):
                obj.set_state(states[k])

    def _state_tree(self) -> dict[str, Any]:
        """Everything that evolves, as data (arrays copied): see :mod:`tedhr_fmu.fmus.fmu_state`."""
        return {"params": {k: (list(v) if isinstance(v, list) else v) for k, v in self._params.items()},
                "inputs": {k: v.copy() for k, v in self._in.items()},
                "outputs": {k: v.copy() for k, v in self._out.items()},
                "time": float(self.time), "phase": self._phase, "initialized": bool(self._initialized),
                "warned": sorted(self._warned), "core": _copy_tree(self._core_state())}

    def _restore(self, tree: dict[str, Any], rollback: bool = True) -> None:
        """Apply a state tree of this FMU's structure: parameters, a rebuild of the core objects, their
        states, then inputs, outputs and time; on any failure the previous state is put back."""
        if tree.get("phase") not in ("instantiated", "init", "step", "terminated"):
            raise FmuError(f"FMU state with an unknown phase {tree.get('phase')!r}")
        before = self._state_tree() if rollback else None
        try:
            for k, v in tree["params"].items():
                kind = self._param_kind[k]
                if kind is tuple:  # in place: the value table (_real_get) holds the list
                    self._params[k][:] = [float(x) for x in v]
                else:
                    self._params[k] = kind(v)
            self.time = float(tree["time"])
            for k, v in tree["inputs"].items():
                self._in[k][:] = v
            self._build()
            self._set_core_state(_copy_tree(tree["core"]))
            for k, v in tree["outputs"].items():
                self._out[k][:] = v
            self._phase, self._initialized = tree["phase"], bool(tree["initialized"])
            self._warned = set(tree["warned"])
        except Exception:
            if before is not None:
                self._restore(before, rollback=False)
            raise
        finally:
            self._native_bind()  # new core arrays: the C step reads these

    def _get_fmu_state(self):
        return self._guard(lambda: {"tedhr_fmu_state": type(self).__name__, "guid": self._guid,
                                    "data": self._state_tree()})

    def _check_state(self, state) -> dict[str, Any]:
        """The tree of ``state`` once it is known to be a state of this FMU (model, GUID, structure)."""
        if not isinstance(state, dict) or "data" not in state:
            err = state.get("error") if isinstance(state, dict) else None
            raise FmuError(f"not a {type(self).__name__} FMU state" + (f": {err}" if err else ""))
        if state.get("tedhr_fmu_state") != type(self).__name__:
            raise FmuError(f"a state of model {state.get('tedhr_fmu_state')!r}, not of {type(self).__name__}")
        if state.get("guid") != self._guid:
            raise FmuError(f"a state of the FMU with GUID {state.get('guid')!r}; this FMU is {self._guid!r} "
                           "(another build)")
        fmu_state.conform(self._state_tree(), state["data"], free_length=("state.warned",))
        return state["data"]

    def _set_fmu_state(self, state):
        self._guard(lambda: self._restore(self._check_state(state)))

    def _serialize_state(self, state) -> bytes:
        """fmi2SerializeFMUstate (our binary): the :mod:`tedhr_fmu.fmus.fmu_state` bytes of a state."""
        return self._guard(lambda: fmu_state.encode(state["data"], state["guid"],
                                                    state["tedhr_fmu_state"]))

    def _deserialize_state(self, data: bytes):
        """fmi2DeSerializeFMUstate (our binary): ``data`` parsed as data (never executed) and checked
        against this FMU (size, version, GUID, model, structure); raises, so that the call returns
        fmi2Error with the reason, on bytes that are not a state of this FMU."""
        def run():
            tree, guid, model = fmu_state.decode(data, self._guid, type(self).__name__)
            state = {"tedhr_fmu_state": model, "guid": guid, "data": tree}
            self._check_state(state)
            return state
        return self._guard(run)

    # pythonfmu's own binary (the fallback) calls these two on the class: the checks then happen
    # in fmi2SetFMUstate (_check_state) instead of fmi2DeSerializeFMUstate
    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        try:
            return fmu_state.encode(state["data"], state["guid"], state["tedhr_fmu_state"])
        except Exception as e:  # noqa: BLE001 - must not raise inside the wrapper (see module doc)
            return fmu_state.encode({"error": f"FMU state not serialisable: {e!r}"}, "", "")

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        try:
            tree, guid, model = fmu_state.decode(data, None, None)
            return {"tedhr_fmu_state": model, "guid": guid, "data": tree}
        except Exception as e:  # noqa: BLE001 - reported by _set_fmu_state
            return {"error": f"FMU state bytes not readable: {e}"}


def _copy_tree(x: Any) -> Any:
    """A copy of a state tree: arrays copied, tuples as lists (as the state format carries them),
    a bit generator's state dict copied."""
    if isinstance(x, np.ndarray):
        return x.copy()
    if isinstance(x, dict):
        return {k: _copy_tree(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_copy_tree(v) for v in x]
    return x
