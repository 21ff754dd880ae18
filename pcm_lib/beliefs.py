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

from .geometry import wrap_angle
from .params import ModelParams


@dataclass
class WorldModel:
    """Believed poses of every entity and the tick each was last corrected."""

    poses: np.ndarray  # (E, 3)
    last_seen: np.ndarray  # (E,) int, -1 if never

    @classmethod
    def initial(cls, poses: np.ndarray) -> "WorldModel":
        """A world model holding ``poses``, none of them corrected yet.

        Parameters
        ----------
        poses : array_like, shape (n_entities, 3)
            Believed floor poses (x, y, theta) in metres and radians; copied.

        Returns
        -------
        WorldModel
            ``last_seen`` (n_entities,) all -1.

        Notes
        -----
        A state's beliefs about entities' positions (Appendix D.2.2 'States', item a).
        """
        poses = np.array(poses, dtype=float)
        return cls(poses, np.full(poses.shape[0], -1, dtype=int))

    def copy(self) -> "WorldModel":
        """An independent copy: its arrays are new.

        Returns
        -------
        WorldModel
            The same poses and last-seen ticks.

        Notes
        -----
        Appendix D.2.2 'States': each agent's state holds its own beliefs.
        """
        return WorldModel(self.poses.copy(), self.last_seen.copy())


@dataclass(frozen=True)
class Sighting:
    """One entity seen by an observer.

    A distinguishable entity comes with its identity.  A look-alike comes with
    its kind and a track id only: the id stays the same while the observer
    keeps it in view, and is new when it is re-acquired, so identity has to be
    inferred by the observer (Situation 4).
    """

    pose: np.ndarray
    entity: int | None = None
    kind: str | None = None
    track: int | None = None


def in_field(viewer_pose: np.ndarray, target_xy: np.ndarray, params: ModelParams) -> np.ndarray:
    """Whether a point is inside the horizontal aperture and range of a viewer's field.

    Parameters
    ----------
    viewer_pose : ndarray, shape (..., 3)
        The viewer's floor pose (x, y, theta) in metres and radians.
    target_xy : ndarray, shape (..., 2) or (..., 3)
        The points' floor positions in metres.
    params : ModelParams
        Gives the horizontal aperture ``fov_h_deg``, the far bound ``far_units``
        and the unit.

    Returns
    -------
    ndarray of bool, shape (...)
        True where |bearing| <= half the aperture and the distance <= the far bound.

    Notes
    -----
    What an agent can witness for Algorithm 3's correctPredictions (docs/model.md,
    rows 'what an agent witnesses' and 'field of view').  The bearing and the
    distance are ``geometry.bearing`` and ``geometry.floor_distance`` from one
    difference of positions.
    """
    viewer_pose = np.asarray(viewer_pose, dtype=float)
    d = np.asarray(target_xy, dtype=float)[..., :2] - viewer_pose[..., :2]
    dx, dy = d[..., 0], d[..., 1]
    b = np.abs(wrap_angle(np.arctan2(dy, dx) - viewer_pose[..., 2]))
    return (b <= params.half_fov_h) & (np.hypot(dx, dy) / params.unit_m <= params.far_units)


def associate(believed: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Match anonymous sightings (k, 2) to believed look-alikes (m, 2) by nearest total distance.

    Parameters
    ----------
    believed : ndarray, shape (m, 2) or (m, 3)
        The believed floor positions of the candidate look-alikes, in metres.
    seen : ndarray, shape (k, 2) or (k, 3)
        The floor positions of the anonymous sightings, in metres.

    Returns
    -------
    ndarray of int, shape (k,)
        For each sighting, the index into ``believed`` it is taken for (-1 if
        none is left), minimising the sum of distances (scipy's
        ``linear_sum_assignment``).

    Notes
    -----
    Situation 4: look-alikes are told apart 'based on their locations' only
    (docs/model.md, row 'look-alikes').
    """
    cost = np.linalg.norm(seen[:, None, :2] - believed[None, :, :2], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    out = np.full(len(seen), -1)
    out[rows] = cols
    return out


def assign_lookalikes(kinds: tuple[str | None, ...], model: WorldModel, seen: list[tuple[str, np.ndarray]],
                      taken: set[int]) -> list[int]:
    """Labels for re-acquired look-alikes ``(kind, pose)``: nearest believed ones not ``taken``.

    Parameters
    ----------
    kinds : tuple of (str or None), length n_entities
        The look-alike class of each entity, None for a distinguishable one.
    model : WorldModel
        The world model whose believed poses (n_entities, 3) are matched.
    seen : list of (str, ndarray)
        The re-acquired sightings: kind and floor pose (3,) in metres and radians.
    taken : set of int
        Entities already labelled this tick, not to be chosen again.

    Returns
    -------
    list of int, length len(seen)
        The entity each sighting is taken for, -1 where no candidate is left.

    Notes
    -----
    Situation 4 (false belief): an observer that did not watch look-alikes swap
    assigns them by where it believes they are (``associate``; docs/model.md,
    row 'look-alikes').
    """
    out = [-1] * len(seen)
    for kind in {k for k, _ in seen}:
        idx = [i for i, (k, _) in enumerate(seen) if k == kind]
        cands = [e for e, k in enumerate(kinds) if k == kind and e not in taken]
        if not cands:
            continue
        match = associate(model.poses[cands], np.stack([seen[i][1] for i in idx]))
        for i, j in zip(idx, match):
            if j >= 0:
                out[i] = cands[j]
    return out


@dataclass
class Beliefs:
    """A subject's own world model and those it attributes to each agent.

    ``tracks`` maps the subject's current look-alike tracks to its labels.
    ``labels[a, e]`` is the label agent a gives (as the subject believes) to
    what the subject calls e: the identity for distinguishable entities, and for
    look-alikes whatever a's own association made of them.
    """

    subject: int
    n_agents: int
    kinds: tuple[str | None, ...]  # look-alike class of each entity, None if distinguishable
    own: WorldModel
    attributed: list[WorldModel]  # one per agent (the subject's own entry mirrors ``own``)
    witnessing: np.ndarray = field(init=False)  # (A, E) bool: agent a saw e last tick (as s believes)
    labels: np.ndarray = field(init=False)  # (A, E) int
    tracks: dict[int, int] = field(default_factory=dict)
    # per other agent, its last ``in_field`` test: (params, its pose and the objects' positions as bytes, result)
    _witnessed: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        e = len(self.kinds)
        self.witnessing = np.zeros((self.n_agents, e), dtype=bool)
        self.labels = np.tile(np.arange(e), (self.n_agents, 1))

    @classmethod
    def initial(cls, subject: int, n_agents: int, kinds: tuple[str | None, ...], poses: np.ndarray) -> "Beliefs":
        """Beliefs in which every world model, own and attributed, is ``poses``.

        Parameters
        ----------
        subject : int
            The subject's index s.
        n_agents : int
            The number of agents A.
        kinds : tuple of (str or None), length n_entities
            The look-alike class of each entity, None for a distinguishable one.
        poses : ndarray, shape (n_entities, 3)
            The initial floor poses in metres and radians.

        Returns
        -------
        Beliefs
            The subject's own model and one attributed model per agent, each a copy.

        Notes
        -----
        Appendix D.2.2 'States', items a and c: beliefs about entities' positions
        and about other agents' beliefs.
        """
        own = WorldModel.initial(poses)
        return cls(subject, n_agents, kinds, own, [own.copy() for _ in range(n_agents)])

    def attributed_poses(self) -> np.ndarray:
        """(A, E, 3) world models attributed to each agent, the subject's own included.

        Returns
        -------
        ndarray, shape (n_agents, n_entities, 3)
            Row a: the poses the subject believes agent a believes, in metres and
            radians; row s is the subject's own model.

        Notes
        -----
        The worlds the other agents appraise in the subject's imagination
        (Appendix B.7.5 'More sophisticated case'; docs/model.md, row 'whose world
        the other appraises').
        """
        worlds = np.array([w.poses for w in self.attributed])
        worlds[self.subject] = self.own.poses
        return worlds

    def _resolve_own(self, sightings: list[Sighting]) -> list[tuple[int, np.ndarray]]:
        """The subject's labels for its sightings: given, kept along a track, or associated."""
        out: list[tuple[int, np.ndarray]] = []
        fresh: list[Sighting] = []
        tracks: dict[int, int] = {}
        for sg in sightings:
            pose = np.asarray(sg.pose, dtype=float)
            if sg.entity is not None:
                out.append((sg.entity, pose))
            elif sg.kind is None or sg.track is None:
                raise ValueError("an anonymous sighting needs a look-alike kind and a track id")
            elif sg.track in self.tracks:
                out.append((self.tracks[sg.track], pose))
                tracks[sg.track] = self.tracks[sg.track]
            else:
                fresh.append(sg)
        if fresh:  # re-acquired look-alikes: by nearest believed position
            taken = {e for e, _ in out}
            labels = assign_lookalikes(self.kinds, self.own, [(sg.kind, np.asarray(sg.pose, float)) for sg in fresh],
                                       taken)
            for sg, e in zip(fresh, labels):
                if e >= 0:
                    out.append((e, np.asarray(sg.pose, dtype=float)))
                    tracks[sg.track] = e
        self.tracks = tracks  # a track ends when its entity leaves the view
        return out

    def _relabel(self, a: int, e: int, label: int) -> None:
        """Agent a now calls the subject's e ``label``; whoever a called so keeps a permutation."""
        row = self.labels[a]
        other = int(np.flatnonzero(row == label)[0])
        row[other], row[e] = row[e], label

    def _in_field(self, a: int, where: np.ndarray, params: ModelParams) -> np.ndarray:
        """``in_field`` of agent a's believed pose and the positions ``where``; equal inputs reuse the last answer."""
        key = self.own.poses[a].tobytes() + where.tobytes()
        last = self._witnessed.get(a)
        if last is not None and last[0] is params and last[1] == key:
            return last[2]
        seen = in_field(self.own.poses[a], where, params)
        self._witnessed[a] = (params, key, seen)
        return seen

    def update(self, own_pose: np.ndarray, sightings: list[Sighting], tick: int, params: ModelParams) -> None:
        """correctPredictions (Algorithm 3): correct what was witnessed, keep the rest.

        The world models are corrected in place.

        Parameters
        ----------
        own_pose : ndarray, shape (3,)
            The subject's own floor pose now, in metres and radians.
        sightings : list of Sighting
            What the subject sees now (``visibility.sightings``).
        tick : int
            The iteration, recorded as ``last_seen`` of what is corrected.
        params : ModelParams
            Gives the field that decides what another agent could witness.

        Raises
        ------
        ValueError
            If an anonymous sighting has no look-alike kind or no track id.

        Notes
        -----
        The subject corrects its own model with its pose and its sightings.  For
        each other agent a, it corrects the model it attributes to a with each
        entity it saw now that it believes a could witness (inside a's field at
        a's believed pose), under a's label for it; a look-alike that a re-acquires
        after not witnessing it is labelled as a would label it, by nearest
        position in a's model.  Agents' poses in every attributed model are the
        subject's own beliefs (only what is believed of objects differs).
        Situation 4 (false belief) and docs/model.md, rows 'what an agent
        witnesses' and 'agents in attributed worlds'.
        """
        s = self.subject
        self.own.poses[s] = own_pose
        self.own.last_seen[s] = tick
        resolved = self._resolve_own(sightings)
        for e, pose in resolved:
            self.own.poses[e] = pose
            self.own.last_seen[e] = tick
        agents = slice(0, self.n_agents)
        objects = [(e, pose) for e, pose in resolved if e >= self.n_agents]
        where = np.array([pose[:2] for _, pose in objects]) if objects else None
        agent_poses, agent_seen = self.own.poses[agents], self.own.last_seen[agents]
        for a in range(self.n_agents):
            if a == s:
                continue
            model = self.attributed[a]
            model.poses[agents] = agent_poses
            model.last_seen[agents] = agent_seen
            now = np.zeros(len(self.kinds), dtype=bool)
            kept, fresh = [], []
            seen = self._in_field(a, where, params).tolist() if objects else ()
            witnessing = self.witnessing[a].tolist()
            for (e, pose), witnessed in zip(objects, seen):
                if not witnessed:
                    continue
                now[e] = True
                if self.kinds[e] is None or witnessing[e]:
                    kept.append((e, pose))
                else:
                    fresh.append((e, pose))
            if fresh:  # a's own association of what it re-acquires, in a's model
                taken = {int(self.labels[a, e]) for e, _ in kept}
                labels = assign_lookalikes(self.kinds, model, [(self.kinds[e], p) for e, p in fresh], taken)
                for (e, _), lab in zip(fresh, labels):
                    if lab >= 0:
                        self._relabel(a, e, lab)
            for e, pose in kept + fresh:
                lab = int(self.labels[a, e])
                model.poses[lab] = pose
                model.last_seen[lab] = tick
            self.witnessing[a] = now
        self.attributed[s] = self.own.copy()
