"""A scene: the domain, its particle sets, neighbour lists and contact states, and the
rebuild cycle that keeps them consistent.

``Scene.rebuild()`` (called by ``maybe_rebuild`` when needed, and once by ``setup``):

1. export every contact state by particle ids (before any slot changes);
2. per set: wrap periodic axes, remove particles beyond open sides (counted), and
   under MPI migrate particles to their new ranks, with their contact table rows
   (``exchange.migrate``, ppme_runtime/mpi.py); (mobile sets) sort the owned particles by
   cell for memory locality;
3. rebuild the ghosts of every set (``exchange.build``) with margin = largest cutoff + skin;
4. rebuild every neighbour list from the cell grid and remap the contact states by ids;
5. remember the positions, so that ``needs_rebuild`` can test the Verlet criterion
   (largest displacement since the build > skin / 2, the skin being the smallest of the
   lists), or a particle beyond an open side (so removal and its count are immediate).

Between rebuilds generated code calls ``update_ghosts(set, names)`` before a neighbour loop
that reads those properties of neighbours, and ``apply_walls`` after a drift.
"""

from __future__ import annotations

import numpy as np

from .contacts import ContactState
from .domain import Domain
from .ghosts import PeriodicSelfExchange
from .neighbours import CellGrid, NeighbourList, rebuild_due
from .particles import ParticleSet


class Scene:
    def __init__(self, domain: Domain, exchange=None, comm=None, sort_by_cell: bool = True):
        self.domain = domain
        self.exchange = exchange if exchange is not None else PeriodicSelfExchange(domain)
        self.comm = comm  # None on one rank; an mpi4py communicator under MPI
        self.sort_by_cell = sort_by_cell
        self.sets: dict[str, ParticleSet] = {}
        self.lists: dict[str, NeighbourList] = {}
        self.contacts: dict[str, ContactState] = {}
        self._ref_pos: dict[str, np.ndarray] = {}
        self.rebuilds = 0
        self.is_setup = False

    # ------------------------------------------------------------------ declaration
    def add_set(self, ps: ParticleSet) -> ParticleSet:
        if ps.name in self.sets:
            raise ValueError(f"particle set {ps.name!r} declared twice")
        if ps.dim != self.domain.dim:
            raise ValueError(f"set {ps.name!r} is {ps.dim}-d in a {self.domain.dim}-d domain")
        self.sets[ps.name] = ps
        return ps

    def neighbour_list(self, name: str, sets: list[str], cutoff: float, skin: float = 0.0,
                       half: bool = False, sources: list[str] | None = None) -> NeighbourList:
        """A list over ``sets``; loops run over ``sources`` (default: the mobile sets)."""
        for s in sets:
            if s not in self.sets:
                raise KeyError(f"neighbour list {name!r}: unknown particle set {s!r}")
        if sources is None:
            sources = [s for s in sets if not self.sets[s].immobile] or list(sets)
        nl = NeighbourList(name, sources, sets, cutoff, skin, half)
        self.lists[name] = nl
        return nl

    def contact(self, name: str, nlist: str, components: int = 1, init=0.0,
                dtype: str = "float64", swap_sign: float = 1.0) -> ContactState:
        cs = ContactState(name, self.lists[nlist], components, init, dtype, swap_sign)
        self.contacts[name] = cs
        return cs

    # ------------------------------------------------------------------ cycle
    @property
    def margin(self) -> float:
        return max((nl.range for nl in self.lists.values()), default=0.0)

    @property
    def skin(self) -> float:
        return min((nl.skin for nl in self.lists.values()), default=np.inf)

    def setup(self) -> None:
        self.rebuild()
        self.is_setup = True

    def needs_rebuild(self, reduce: bool = True) -> bool:
        """Whether a rebuild is due (on any rank; ``reduce=False``: on this rank only,
        for a caller that folds the flag into its own reduction, ppme_runtime/mpi.py)."""
        d = self.domain
        check = d.open.copy()
        if not self.lists:
            check |= d.periodic  # no ghosts to hide a crossing: wrap it now
        half_skin2 = (0.5 * self.skin) ** 2
        flag = False
        for name, ps in self.sets.items():
            if ps.immobile or ps.n_local == 0:
                continue
            pos = ps.arrays["pos"]
            ref = self._ref_pos.get(name)
            moved = bool(self.lists) and ref is not None
            if moved and ref.shape[0] != ps.n_local:
                flag = True
                break
            # the sides and the displacement in one pass (ppme_runtime/neighbours.py)
            if rebuild_due(pos, ref if moved else pos, ps.n_local, d.lo, d.hi, check,
                           half_skin2, moved):
                flag = True
                break
        if reduce and self.comm is not None:
            from mpi4py import MPI  # only under MPI

            flag = bool(self.comm.allreduce(flag, op=MPI.LOR))
        return flag

    def maybe_rebuild(self) -> bool:
        if not self.is_setup:
            self.setup()
            return True
        if self.needs_rebuild():
            self.rebuild()
            return True
        return False

    def reorder(self, set_name: str, order: np.ndarray) -> None:
        """Reorder the owned particles of a set (new slot i = old slot order[i]) and rebuild,
        keeping the contact state (exported by ids before the slots change)."""
        tables = {name: cs.export(self.sets) for name, cs in self.contacts.items()}
        self.sets[set_name].permute(order)
        self.rebuild(tables)

    def rebuild(self, tables: dict | None = None) -> None:
        if tables is None:
            tables = {name: cs.export(self.sets) for name, cs in self.contacts.items()}
        d = self.domain
        margin = self.margin
        n_all = sum(ps.n_local for ps in self.sets.values())
        for ps in self.sets.values():
            ps.n_ghost = 0
            if ps.immobile and ps.grid_shape is not None:
                continue
            n = ps.n_local
            if not ps.immobile:
                d.wrap(ps.arrays["pos"][:n])
                out = d.outside_open(ps.arrays["pos"][:n])
                if out.any():
                    ps.remove(out)
        # cell grid over the domain plus the ghost margin (cells of side >= cutoff + skin)
        lo, hi = d.lo - margin, d.hi + margin
        migrate = getattr(self.exchange, "migrate", None)
        if migrate is not None:
            # MPI (ppme_runtime/mpi.py): particles move to the rank owning their position,
            # with their contact rows; the cell grid then covers this rank's box + margin
            tables = migrate(self, tables)
            n_all = sum(ps.n_local for ps in self.sets.values())
            lo, hi = self.exchange.region(margin)
        grid = None
        if self.lists:
            grid = CellGrid(lo, hi, margin, n_all * 2)
        for ps in self.sets.values():
            if self.sort_by_cell and grid is not None and not ps.immobile and ps.grid_shape is None:
                cell, _, order = grid.bin(ps.arrays["pos"], ps.n_local)
                ps.permute(order)
        if self.lists:
            self.exchange.build(list(self.sets.values()), margin)
            for nl in self.lists.values():
                nl.build(self.sets, grid)
        for name, cs in self.contacts.items():
            cs.remap(self.sets, tables[name])
        self._ref_pos = {name: ps.arrays["pos"][: ps.n_local].copy()
                         for name, ps in self.sets.items() if not ps.immobile}
        self.rebuilds += 1

    # ------------------------------------------------------------------ between rebuilds
    def update_ghosts(self, set_name: str, names=("pos",)) -> None:
        if self.lists:
            self.exchange.update(self.sets[set_name], names)

    def apply_walls(self, set_name: str, vel: str | None = "v") -> int:
        ps = self.sets[set_name]
        v = ps.arrays[vel] if vel is not None and vel in ps.arrays else None
        return self.domain.reflect(ps.arrays["pos"], v, ps.n_local)

    def __getitem__(self, name: str) -> ParticleSet:
        return self.sets[name]
