"""What a mind believes about the world, and what it believes others believe.

Appendix 'States' (a state holds beliefs about entities' positions and about
others' beliefs), Algorithm 3's ``correctPredictions`` ('an agent was unable to
correct what it could not witness') and Situation 4 (false belief): the
subject keeps its own world model, and for each other agent the world model it
attributes to that agent, which it corrects only with what it believes that
agent could witness.

Look-alike entities (Situation 4: 'the two cubes were made indistinguishable
by the agents except based on their locations') carry no identity when an
observer re-acquires them after losing sight: the observer assigns such
sightings to the look-alikes it believes in by nearest position.  An agent
that did not watch two look-alike cubes swap therefore keeps believing each is
where it was, and a subject that watched that agent look away predicts it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from .geometry import bearing, floor_distance
from .params import ModelParams


@dataclass
class WorldModel:
    """Believed poses of every entity and the tick each was last corrected."""

    poses: np.ndarray  # (E, 3)
    last_seen: np.ndarray  # (E,) int, -1 if never

    @classmethod
    def initial(cls, poses: np.ndarray) -> "WorldModel":
        poses = np.array(poses, dtype=float)
        return cls(poses, np.full(poses.shape[0], -1, dtype=int))

    def copy(self) -> "WorldModel":
        return WorldModel(self.poses.copy(), self.last_seen.copy())


@dataclass(frozen=True)
class Sighting:
    """One entity seen by an observer: with identity, or only its look-alike class."""

    pose: np.ndarray
    entity: int | None = None  # None: anonymous look-alike
    kind: str | None = None


def in_field(viewer_pose: np.ndarray, target_xy: np.ndarray, params: ModelParams) -> np.ndarray:
    """Whether a point is inside the horizontal aperture and range of a viewer's field."""
    b = np.abs(bearing(viewer_pose, target_xy))
    d = floor_distance(viewer_pose, target_xy) / params.unit_m
    return (b <= params.half_fov_h) & (d <= params.far_units)


def associate(believed: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Match anonymous sightings (k, 2) to believed look-alikes (m, 2) by nearest total distance.

    Returns, for each sighting, the index into ``believed`` it is taken for.
    """
    cost = np.linalg.norm(seen[:, None, :2] - believed[None, :, :2], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    out = np.full(len(seen), -1)
    out[rows] = cols
    return out


def resolve_sightings(kinds: tuple[str | None, ...], model: WorldModel,
                      sightings: list[Sighting]) -> list[tuple[int, np.ndarray]]:
    """Identities of sightings in ``model``: given, or by association for look-alikes."""
    out = [(s.entity, np.asarray(s.pose, dtype=float)) for s in sightings if s.entity is not None]
    anon: dict[str, list[np.ndarray]] = {}
    for s in sightings:
        if s.entity is None:
            if s.kind is None:
                raise ValueError("an anonymous sighting needs a look-alike kind")
            anon.setdefault(s.kind, []).append(np.asarray(s.pose, dtype=float))
    taken = {e for e, _ in out}
    for kind, poses in anon.items():
        cands = [i for i, k in enumerate(kinds) if k == kind and i not in taken]
        if not cands:
            continue
        seen = np.stack(poses)
        match = associate(model.poses[cands], seen)
        out += [(cands[j], seen[i]) for i, j in enumerate(match) if j >= 0]
    return out


@dataclass
class Beliefs:
    """A subject's own world model and those it attributes to each agent."""

    subject: int
    n_agents: int
    kinds: tuple[str | None, ...]  # look-alike class of each entity, None if distinguishable
    own: WorldModel
    attributed: list[WorldModel]  # one per agent (the subject's own entry mirrors ``own``)
    witnessing: np.ndarray = field(init=False)  # (A, E) bool: agent a saw e last tick (as s believes)

    def __post_init__(self) -> None:
        self.witnessing = np.zeros((self.n_agents, len(self.kinds)), dtype=bool)

    @classmethod
    def initial(cls, subject: int, n_agents: int, kinds: tuple[str | None, ...], poses: np.ndarray) -> "Beliefs":
        own = WorldModel.initial(poses)
        return cls(subject, n_agents, kinds, own, [own.copy() for _ in range(n_agents)])

    def attributed_poses(self) -> np.ndarray:
        """(A, E, 3) world models attributed to each agent, the subject's own included."""
        worlds = np.stack([w.poses for w in self.attributed])
        worlds[self.subject] = self.own.poses
        return worlds

    def update(self, own_pose: np.ndarray, sightings: list[Sighting], tick: int, params: ModelParams) -> None:
        """correctPredictions (Algorithm 3): correct what was witnessed, keep the rest.

        The subject corrects its own model with its pose and its sightings.  For
        each other agent a, it corrects the model it attributes to a with each
        entity it saw now that it believes a could witness (inside a's field at
        a's believed pose); a look-alike that a re-acquires after not
        witnessing it is assigned as a would assign it, by nearest position in
        a's model.
        """
        s = self.subject
        self.own.poses[s] = own_pose
        self.own.last_seen[s] = tick
        resolved = resolve_sightings(self.kinds, self.own, sightings)
        for e, pose in resolved:
            self.own.poses[e] = pose
            self.own.last_seen[e] = tick
        for a in range(self.n_agents):
            if a == s:
                continue
            model = self.attributed[a]
            a_pose = self.own.poses[a]
            # agents' poses: a knows its own; of the others it knows what it sees
            model.poses[a] = a_pose
            model.last_seen[a] = tick
            now = np.zeros(len(self.kinds), dtype=bool)
            tracked, reacquired = [], []
            for e, pose in resolved:
                if e == a or not bool(in_field(a_pose, pose[None, :2], params)[0]):
                    continue
                now[e] = True
                if self.kinds[e] is not None and not self.witnessing[a, e]:
                    reacquired.append(Sighting(pose, None, self.kinds[e]))
                else:
                    tracked.append((e, pose))
            if reacquired:
                # a's own data association of what it re-acquires, in a's model
                tracked += resolve_sightings(self.kinds, model, reacquired)
            for e, pose in tracked:
                model.poses[e] = pose
                model.last_seen[e] = tick
            self.witnessing[a] = now
        self.attributed[s] = self.own.copy()
