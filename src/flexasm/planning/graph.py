"""The AND/OR graph of a product (Publication 1 Sec. 5.2; Homem de Mello and Sanderson 1990).

An OR node is a subassembly (a set of part indices); an AND edge is a feasible cut of a node into
a moving side and a fixed side. A cut is feasible when

- both sides are connected in the contact graph (unconnected subassemblies are pruned),
- the union of the moving side's disassembly maps against the fixed side leaves a free direction,
- both sides are gravity-stable states (`stable`): no part of them would fall off,
- a tightened joint (screw, bracket, slot nut, profile) parts only by the screw alone leaving
  (unscrewing; the maps know no thread or clamping, so without this rule a bracket could be
  pulled off with its screws in it, or a profile slid off its clamped nut).

Generation starts from the whole product and cuts the head of a priority queue from the tail:
single parts first, by type (screws, then brackets, slot nuts, profiles, mesh parts: the order in
which a kit structure comes apart), screws near the last removed screw before the others
(re-prioritisation), ties in a random order drawn from the caller's Generator (the shuffle).
Nodes with at most `full_below` parts get every connected cut (the complete graph below them);
larger nodes keep their `branching` best feasible single-part cuts, and past `max_nodes` nodes only
their best one.

`blocking_pairs` explains a node without any feasible cut: which part is held by which.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from flexasm.planning.config import GraphSettings
from flexasm.planning.disassembly import DisassemblyMaps
from flexasm.planning.spec import Product

# Priority of a part type as the moving side of a cut (lower first): Publication 1 Sec. 5.2 assigns
# "standard priorities to single parts"; this is the order in which a screwed kit joint comes apart.
TYPE_RANK = {"screw": 0, "angle_bracket": 1, "slot_nut": 2, "profile": 3, "mesh": 3}
# Parts that do not fall in any state: a screw in its thread, a spring-loaded slot nut (item "Slot
# Nut 8 St M8" with spring) in its slot, an angle bracket pressed into its corner by the tool until
# its first screw holds it. Modelled: the gravity check is about profiles and mesh parts. A group the
# gripper carries has no tool pressing its brackets: there an unscrewed bracket must rest on a part.
SELF_HOLDING = ("screw", "slot_nut", "angle_bracket")
SELF_HOLDING_CARRIED = ("screw", "slot_nut")
TABLE_GAP = 1e-3  # m, a part whose lowest point is this close to the table's plane rests on it (modelled)


@dataclass(frozen=True)
class Cut:
    """An AND edge: `moving` leaves `fixed` along any of `free` (disassembly directions, indices)."""

    node: frozenset
    moving: frozenset
    fixed: frozenset
    free: tuple[int, ...]


@dataclass
class AndOrGraph:
    product: Product
    maps: DisassemblyMaps
    nodes: set = field(default_factory=set)
    cuts: dict = field(default_factory=dict)  # node -> [Cut]
    pruned: int = 0  # cuts refused for connectivity or stability
    truncated: bool = False  # max_nodes reached somewhere

    @property
    def root(self) -> frozenset:
        return frozenset(range(len(self.product.parts)))

    @property
    def n_edges(self) -> int:
        return sum(len(v) for v in self.cuts.values())

    def count_trees(self, node: frozenset | None = None) -> int:
        """Assembly trees (AND/OR trees) below `node`; 0 when it cannot be taken apart."""
        memo: dict = {}

        def trees(s):
            if len(s) == 1:
                return 1
            if s not in memo:
                memo[s] = sum(trees(c.moving) * trees(c.fixed) for c in self.cuts.get(s, []))
            return memo[s]

        return trees(self.root if node is None else node)

    def count_sequences(self, node: frozenset | None = None) -> int:
        """Linear assembly sequences (orders of the joining operations) below `node`: the trees with
        the interleavings of their two sides' operations."""
        memo: dict = {}

        def seqs(s):
            if len(s) == 1:
                return 1
            if s not in memo:
                memo[s] = sum(seqs(c.moving) * seqs(c.fixed) * math.comb(len(s) - 2, len(c.moving) - 1)
                              for c in self.cuts.get(s, []))
            return memo[s]

        return seqs(self.root if node is None else node)

    def to_json(self) -> dict:
        names = self.product.names
        order = sorted(self.nodes, key=lambda s: (-len(s), sorted(s)))
        ids = {s: k for k, s in enumerate(order)}
        D = self.maps.D
        return {
            "nodes": [{"id": ids[s], "parts": [names[i] for i in sorted(s)]} for s in order],
            "edges": [{"node": ids[c.node], "moving": ids[c.moving], "fixed": ids[c.fixed],
                       "free_directions": np.round(D[list(c.free)], 4).tolist()}
                      for s in order for c in self.cuts.get(s, [])],
        }

    def to_dot(self) -> str:
        """Graphviz source: OR nodes as boxes, AND edges as points joining a node to its two sides."""
        names = self.product.names
        order = sorted(self.nodes, key=lambda s: (-len(s), sorted(s)))
        ids = {s: k for k, s in enumerate(order)}
        lines = ["digraph and_or {", "  rankdir=TB; node [shape=box, fontsize=9];"]
        for s in order:
            label = " ".join(names[i] for i in sorted(s)) if len(s) <= 8 else f"{len(s)} parts"
            lines.append(f'  n{ids[s]} [label="{label}"];')
        k = 0
        for s in order:
            for c in self.cuts.get(s, []):
                lines.append(f"  a{k} [shape=point];")
                lines.append(f"  n{ids[s]} -> a{k} [arrowhead=none];")
                lines.append(f"  a{k} -> n{ids[c.moving]} [label=move, fontsize=7];")
                lines.append(f"  a{k} -> n{ids[c.fixed]};")
                k += 1
        lines.append("}")
        return "\n".join(lines) + "\n"


class _Analysis:
    """Packed maps and the relations the cuts need, for fast set operations."""

    def __init__(self, product: Product, maps: DisassemblyMaps):
        self.product, self.maps = product, maps
        n, M = len(product.parts), len(maps.D)
        self.n, self.M = n, M
        self.packed = np.packbits(maps.blocked, axis=2)  # (n, n, W) uint8, bit k: blocked along D[k]
        full = np.packbits(np.ones(M, dtype=bool))
        self.full = full  # (W,) the all-blocked word pattern
        self.adj = [set(np.flatnonzero(maps.contact[i])) - {i} for i in range(n)]
        self.types = [p.type for p in product.parts]
        self.g = int(np.argmax(maps.D @ product.gravity))  # the direction nearest to gravity
        self.centre = np.array([p.H_WP[:3, :3] @ p.geom.centre_of_mass + p.H_WP[:3, 3] for p in product.parts])
        # the lowest extent of each part along gravity, and the table (the product's lowest plane)
        depth = []
        for p in product.parts:
            v = p.geom.mesh.bounds
            corners = np.array(np.meshgrid(*v.T, indexing="ij")).reshape(3, -1).T @ p.H_WP[:3, :3].T + p.H_WP[:3, 3]
            depth.append(float(np.max(corners @ product.gravity)))
        self.depth = np.array(depth)
        self.on_table = (self.depth >= self.depth.max() - TABLE_GAP) if product.table else np.zeros(n, bool)
        self.fasteners = []  # (bracket, profile, screw, nut) per connection
        idx = {nm: k for k, nm in enumerate(product.names)}
        for c in product.connections:
            self.fasteners.append((idx[c.bracket], idx[c.profile], idx[c.screw], idx[c.nut]))

    def free(self, moving, fixed) -> np.ndarray:
        """(M,) bool free directions of `moving` against `fixed`."""
        w = np.bitwise_or.reduce(self.packed[np.ix_(list(moving), list(fixed))].reshape(-1, self.packed.shape[2]),
                                 axis=0)
        return ~np.unpackbits(w, count=self.M).astype(bool)

    def connected(self, s) -> bool:
        s = set(s)
        start = next(iter(s))
        seen, todo = {start}, [start]
        while todo:
            for j in self.adj[todo.pop()] & s:
                if j not in seen:
                    seen.add(j)
                    todo.append(j)
        return len(seen) == len(s)

    def support(self, s) -> int:
        """The part in the fixture: the product's base, else the lowest part along gravity that a fixture
        holds (a profile or a mesh part before a slot nut, bracket or screw: a profile with its first nut
        lies in the nut fixture by the profile)."""
        if self.product.base in s:
            return self.product.base
        return max(s, key=lambda i: (self.types[i] not in SELF_HOLDING,
                                     float(self.centre[i] @ self.product.gravity), -i))

    def stable(self, s, carried: bool = False) -> bool:
        """No part of `s` falls along gravity. Held are: the support (fixture), parts resting on the
        table, screws and spring slot nuts (they hold themselves), parts that the others block
        along gravity, and, spreading from those, a bracket and a profile that a complete joint
        (screw, bracket, slot nut, profile all in `s`) screws to a held part. `carried`: the group is the
        moving side, held by the gripper at its support (`SELF_HOLDING_CARRIED`)."""
        if len(s) == 1:
            return True
        s = frozenset(s)
        others = list(s)
        held = {self.support(s)}
        for i in s:
            if self.types[i] in (SELF_HOLDING_CARRIED if carried else SELF_HOLDING) or self.on_table[i]:
                held.add(i)
            elif self.maps.blocked[i, [j for j in others if j != i], self.g].any():
                held.add(i)
        screwed = [(b, p) for b, p, sc, nu in self.fasteners if {b, p, sc, nu} <= s]
        grew = True
        while grew and len(held) < len(s):
            grew = False
            for b, p in screwed:
                if (b in held) != (p in held):
                    held |= {b, p}
                    grew = True
        return len(held) == len(s)


def _bipartitions(s: frozenset):
    """Unordered splits of s into two non-empty sides (the first side holds min(s))."""
    items = sorted(s)
    first, rest = items[0], items[1:]
    for r in range(0, len(rest)):
        for comb in itertools.combinations(rest, r):
            a = frozenset((first,) + comb)
            yield a, s - a


def build_graph(product: Product, maps: DisassemblyMaps, settings: GraphSettings = GraphSettings(),
                rng: np.random.Generator | None = None) -> AndOrGraph:
    """The AND/OR graph from the whole product down to single parts (see the module doc)."""
    rng = np.random.default_rng(0) if rng is None else rng
    A = _Analysis(product, maps)
    graph = AndOrGraph(product, maps)
    shuffle = rng.permutation(A.n)  # tie-breaking order of equal priorities
    todo = [(graph.root, None)]  # (node, the screw removed last on the way here)
    while todo:
        s, last_screw = todo.pop()
        if s in graph.nodes:
            continue
        graph.nodes.add(s)
        if len(s) == 1:
            continue
        cuts = _cuts(A, s, settings, last_screw, shuffle, graph)
        graph.cuts[s] = cuts
        for c in cuts:
            mv = next(iter(c.moving))
            screw = mv if len(c.moving) == 1 and A.types[mv] == "screw" else last_screw
            for side in (c.fixed, c.moving):
                if side not in graph.nodes:
                    todo.append((side, screw))
    return graph


def _priority(A: _Analysis, i: int, last_screw, near: float, shuffle) -> tuple:
    close = (last_screw is not None and A.types[i] == "screw"
             and np.linalg.norm(A.centre[i] - A.centre[last_screw]) <= near)
    return (TYPE_RANK.get(A.types[i], 3), 0 if close else 1, int(shuffle[i]))


def _threads_ok(A: _Analysis, moving, fixed) -> bool:
    """A tightened screw clamps its bracket, slot nut and profile together: a cut through such a
    joint is feasible only as the screw alone leaving (unscrewed along its axis)."""
    if len(moving) == 1 and A.types[next(iter(moving))] == "screw":
        return True
    if len(fixed) == 1 and A.types[next(iter(fixed))] == "screw":
        return True
    for joint in A.fasteners:
        if joint[2] not in moving and joint[2] not in fixed:
            continue  # the screw is not in this node: the joint is open
        sides = {j in moving for j in joint if j in moving or j in fixed}
        if len(sides) > 1:
            return False
    return True


def _cut(A: _Analysis, s, moving, fixed, graph) -> Cut | None:
    if not _threads_ok(A, moving, fixed):
        return None
    if not (A.connected(moving) and A.connected(fixed)):
        graph.pruned += 1
        return None
    free = A.free(moving, fixed)
    if not free.any():
        return None
    # the fixed side holds the support (the fixture part); swap so the moving side does not
    if A.support(s) in moving:
        moving, fixed = fixed, moving
        free = free[A.maps.antipode]
    if not (A.stable(fixed) and A.stable(moving, carried=True)):
        graph.pruned += 1
        return None
    return Cut(s, frozenset(moving), frozenset(fixed), tuple(int(k) for k in np.flatnonzero(free)))


def _cuts(A: _Analysis, s: frozenset, settings: GraphSettings, last_screw, shuffle, graph) -> list[Cut]:
    if len(s) <= settings.full_below:
        out = [c for a, b in _bipartitions(s) if (c := _cut(A, s, a, b, graph)) is not None]
        return out
    near = settings.screw_neighbourhood_mm * 1e-3
    base = A.support(s)
    keep = 1 if len(graph.nodes) > settings.max_nodes else settings.branching
    graph.truncated |= keep == 1
    out = []
    for i in sorted((i for i in s if i != base), key=lambda i: _priority(A, i, last_screw, near, shuffle)):
        c = _cut(A, s, frozenset([i]), s - {i}, graph)
        if c is not None:
            out.append(c)
            if len(out) >= keep:
                break
    return out


def blocking_pairs(product: Product, maps: DisassemblyMaps, node: frozenset | None = None) -> list[dict]:
    """For each part of `node` that cannot leave the others alone: the parts whose maps block it."""
    A = _Analysis(product, maps)
    s = frozenset(range(A.n)) if node is None else node
    out = []
    for i in sorted(s):
        rest = sorted(s - {i})
        if not rest or A.free([i], rest).any():
            continue
        blockers = [product.names[j] for j in rest if maps.blocked[i, j].any() and maps.contact[i, j]]
        out.append({"part": product.names[i], "blocked_by": blockers})
    return out
