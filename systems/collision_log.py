"""Simulation only: which geometries other than the pad touched something, and when.

The probe controller sees a collision from hardware signals (systems/motion_monitor.py); in
simulation the report also names the geometry pair from the plant's ContactResults. The pure
core :func:`collision_pairs` lists the pairs of one ContactResults that involve none of the
pad's geometries; :class:`CollisionLog` samples it periodically and keeps, in its abstract
state, one :class:`Collision` record per pair each time the pair starts touching.
"""

from __future__ import annotations

import dataclasses

from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import LeafSystem


@dataclasses.dataclass(frozen=True)
class Collision:
    """A pair of geometries (scoped names, sorted) that began touching at ``t`` [s]."""

    t: float
    geometry_a: str
    geometry_b: str

    def describe(self) -> str:
        return f"{self.geometry_a} touched {self.geometry_b} at t = {self.t:.2f} s"


def collision_pairs(contact_results, names: dict[int, str], ignore: frozenset[int]
                    ) -> frozenset[tuple[str, str]]:
    """Name pairs of every hydroelastic and point contact in ``contact_results`` that involves
    none of the geometry ids (``GeometryId.get_value()``) in ``ignore``."""
    pairs = set()
    for i in range(contact_results.num_hydroelastic_contacts()):
        surface = contact_results.hydroelastic_contact_info(i).contact_surface()
        pairs.add((surface.id_M().get_value(), surface.id_N().get_value()))
    for i in range(contact_results.num_point_pair_contacts()):
        pp = contact_results.point_pair_contact_info(i).point_pair()
        pairs.add((pp.id_A.get_value(), pp.id_B.get_value()))
    out = set()
    for a, b in pairs:
        if a in ignore or b in ignore:
            continue
        out.add(tuple(sorted((names.get(a, f"geometry {a}"), names.get(b, f"geometry {b}")))))
    return frozenset(out)


class _LogState:
    """The log's abstract state: the pairs touching at the last sample and the records so far.
    Immutable, so Drake's copies of the state (two per update) share it instead of deep-copying
    a growing tuple of records at every sample."""

    __slots__ = ("active", "records")

    def __init__(self, active: frozenset = frozenset(), records: tuple = ()):
        self.active, self.records = active, records

    def __deepcopy__(self, memo):
        return self

    def __copy__(self):
        return self


class CollisionLog(LeafSystem):
    """Samples ``contact_results`` every ``period_s`` (the station: every plant step, so a
    record's time is the first contact's to one step) and records each new non-pad pair.

    Input: ``contact_results`` (the plant's ContactResults). Output: ``collisions`` (abstract
    tuple of :class:`Collision`, in time order). ``names``: geometry id value -> scoped name;
    ``ignore``: ids of the pad's geometries (its contacts are the survey's, not collisions).
    """

    def __init__(self, names: dict[int, str], ignore, period_s: float = 0.05):
        super().__init__()
        self._names = dict(names)
        self._ignore = frozenset(ignore)
        self._input = self.DeclareAbstractInputPort("contact_results",
                                                   AbstractValue.Make(ContactResults()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_LogState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "collisions", lambda: AbstractValue.Make(()),
            lambda ctx, out: out.set_value(ctx.get_abstract_state(self._state).get_value().records),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def _update(self, context, state):
        log = context.get_abstract_state(self._state).get_value()
        now = collision_pairs(self._input.Eval(context), self._names, self._ignore)
        if now != log.active:
            t = context.get_time()
            records = log.records + tuple(Collision(t, a, b) for a, b in sorted(now - log.active))
            state.get_mutable_abstract_state(int(self._state)).set_value(_LogState(now, records))


__all__ = ["Collision", "CollisionLog", "collision_pairs"]
