"""The move set and how a move changes a pose (Appendix 'Simplest case'; Algorithms 3-4).

The paper's repertoire is 'moving in a given direction, orienting in a given
direction, or not moving'.  A move is (forward distance, turn angle) in the
agent's frame, turning first.  A move into another body is blocked: the agent
keeps its position (a turn still happens).  The same rule serves the world and,
when ``imagined_collisions`` is set, the subject's imagination.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import ModelParams


@dataclass(frozen=True)
class MoveSet:
    names: tuple[str, ...]
    forward_m: np.ndarray  # (M,)
    turn_rad: np.ndarray  # (M,)

    @classmethod
    def from_params(cls, params: ModelParams) -> "MoveSet":
        """stay, forward, left, right (and back if allowed), in this order.

        Parameters
        ----------
        params : ModelParams
            Gives ``step_m`` (metres), ``turn_deg`` (degrees) and ``allow_backward``.

        Returns
        -------
        MoveSet
            The names and the (M,) forward distances (metres) and turns (radians).

        Notes
        -----
        Appendix B.7.2 'Simplest case': 'moving in a given direction, orienting in
        a given direction, or not moving' (docs/model.md, row 'move set').  'stay'
        first: the predicted other, whose ties are broken by order, stays when
        nothing distinguishes its moves (docs/model.md, row 'the other's predicted
        move').
        """
        t = math.radians(params.turn_deg)
        names = ["stay", "forward", "left", "right"]
        fwd = [0.0, params.step_m, 0.0, 0.0]
        turn = [0.0, 0.0, t, -t]
        if params.allow_backward:
            names.append("back")
            fwd.append(-params.step_m)
            turn.append(0.0)
        return cls(tuple(names), np.array(fwd), np.array(turn))

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """The index of the move called ``name`` in this set.

        Parameters
        ----------
        name : str
            A move's name ('stay', 'forward', 'left', 'right' or 'back').

        Returns
        -------
        int
            Its index into ``names``, ``forward_m`` and ``turn_rad``.

        Raises
        ------
        ValueError
            If the set has no such move; the message lists the set.

        Notes
        -----
        The move set of docs/model.md, row 'move set'.
        """
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"unknown move {name!r}; the move set is {list(self.names)}") from None


def apply_moves(poses: np.ndarray, forward_m: np.ndarray, turn_rad: np.ndarray) -> np.ndarray:
    """Unobstructed result of each move from each pose: (..., 3) x (M,) -> (..., M, 3).

    Parameters
    ----------
    poses : ndarray, shape (..., 3)
        Floor poses (x, y, theta) in metres and radians.
    forward_m : ndarray, shape (M,)
        The forward distance of each move, in metres, after its turn.
    turn_rad : ndarray, shape (M,)
        The turn of each move, in radians, positive to the left.

    Returns
    -------
    ndarray, shape (..., M, 3)
        The pose after each move from each pose (theta not wrapped).

    Notes
    -----
    Appendix B.7.2 'Simplest case': the repertoire is 'moving in a given
    direction, orienting in a given direction, or not moving'; the move set is
    an open choice (docs/model.md, row 'move set').
    """
    poses = np.asarray(poses, dtype=float)[..., None, :]
    theta = poses[..., 2] + turn_rad
    x = poses[..., 0] + forward_m * np.cos(theta)
    y = poses[..., 1] + forward_m * np.sin(theta)
    return np.stack([x, y, theta], axis=-1)


def blocked(old_xy: np.ndarray, new_xy: np.ndarray, radius: float, obstacles_xy: np.ndarray,
            obstacle_radii: np.ndarray) -> np.ndarray:
    """Whether each move ends inside an obstacle's footprint while closing in on it.

    Parameters
    ----------
    old_xy : ndarray, shape (..., 2)
        Floor positions before the moves, in metres.
    new_xy : ndarray, shape (..., 2)
        Floor positions after the moves, in metres.
    radius : float
        The mover's footprint radius, in metres.
    obstacles_xy : ndarray, shape (..., K, 2)
        The K obstacles' floor positions, broadcast against ``old_xy``.
    obstacle_radii : ndarray, shape (K,)
        Their footprint radii, in metres.

    Returns
    -------
    ndarray of bool, shape (...)
        True where the move is blocked.

    Notes
    -----
    Algorithm 3's updateEntitiesPositions: an action can fail, e.g. when it is
    blocked.  Footprints are discs (``Body.footprint_radius_m``).  Moving away
    from a body one already overlaps is allowed, so nobody is ever stuck
    (docs/model.md, row 'collisions').
    """
    dn = new_xy[..., None, :] - obstacles_xy
    do = old_xy[..., None, :] - obstacles_xy
    new_d2 = dn[..., 0] ** 2 + dn[..., 1] ** 2  # squared distances: same comparisons, no roots
    old_d2 = do[..., 0] ** 2 + do[..., 1] ** 2
    limit2 = (radius + obstacle_radii) ** 2
    return ((new_d2 < limit2) & (new_d2 < old_d2)).any(axis=-1)


def resolve_moves(poses: np.ndarray, forward_m: np.ndarray, turn_rad: np.ndarray, radius: float,
                  obstacles_xy: np.ndarray, obstacle_radii: np.ndarray) -> np.ndarray:
    """apply_moves, with blocked translations cancelled: (..., 3) -> (..., M, 3).

    Parameters
    ----------
    poses : ndarray, shape (..., 3)
        Floor poses (x, y, theta) in metres and radians.
    forward_m : ndarray, shape (M,)
        The forward distance of each move, in metres.
    turn_rad : ndarray, shape (M,)
        The turn of each move, in radians.
    radius : float
        The mover's footprint radius, in metres.
    obstacles_xy : ndarray, shape (..., K, 2)
        The K obstacles' floor positions, the same for every move of a pose.
    obstacle_radii : ndarray, shape (K,)
        Their footprint radii, in metres.

    Returns
    -------
    ndarray, shape (..., M, 3)
        The pose after each move; a blocked move keeps its position and still turns.

    Notes
    -----
    Algorithm 3's updateEntitiesPositions in the world, and the subject's
    imagination when ``imagined_collisions`` is set (docs/model.md, row
    'collisions').
    """
    poses = np.asarray(poses, dtype=float)
    cand = apply_moves(poses, forward_m, turn_rad)
    old = np.broadcast_to(poses[..., None, :2], cand[..., :2].shape)
    obs = np.asarray(obstacles_xy, dtype=float)[..., None, :, :]
    stop = blocked(old, cand[..., :2], radius, obs, obstacle_radii)
    cand[..., :2] = np.where(stop[..., None], old, cand[..., :2])
    return cand
