"""Noise generators' state as an immutable value (abstract state of the sensor systems).

Drake copies a system's abstract state around every unrestricted update (the update writes
into a copy of the state); the copy of a Python value is its ``copy.deepcopy``. A
``numpy.random.Generator``'s deep copy pickles it (~50 us), and the closed loop copied one
about 7000 times in a 20 s run (0.5 s). :class:`RngState` holds only the PCG64 state (two
integers), is never changed once built, and is therefore its own copy: an update takes a
:meth:`RngState.generator` at that state, draws, and stores :meth:`RngState.of` the result.
The draws are those of the generator the state came from (the same numbers, test).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_SEED = np.random.SeedSequence(0)  # any: a new generator's state is overwritten at once


@dataclass(frozen=True)
class RngState:
    """The state of a PCG64 generator (numpy's ``default_rng``), immutable."""

    state: int
    inc: int
    has_uint32: int = 0
    uinteger: int = 0

    @staticmethod
    def seeded(seed) -> RngState:
        """The state of ``numpy.random.default_rng(seed)``."""
        return RngState.of(np.random.default_rng(seed))

    @staticmethod
    def of(g: np.random.Generator) -> RngState:
        """The current state of a PCG64 generator."""
        st = g.bit_generator.state
        if st["bit_generator"] != "PCG64":
            raise TypeError(f"RngState holds PCG64 states, not {st['bit_generator']}")
        return RngState(st["state"]["state"], st["state"]["inc"], st["has_uint32"],
                        st["uinteger"])

    def generator(self) -> np.random.Generator:
        """A new generator at this state (drawing from it does not change this value)."""
        bg = np.random.PCG64(_SEED)
        bg.state = {"bit_generator": "PCG64", "state": {"state": self.state, "inc": self.inc},
                    "has_uint32": self.has_uint32, "uinteger": self.uinteger}
        return np.random.Generator(bg)

    def __copy__(self) -> RngState:
        return self

    def __deepcopy__(self, memo) -> RngState:
        return self


__all__ = ["RngState"]
