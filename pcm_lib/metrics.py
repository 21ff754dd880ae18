"""Behavioural metrics (Appendix 'Behavioural metrics and data analysis')."""

from __future__ import annotations

import numpy as np

from .geometry import floor_distance, heading_vector


def aa_move(agent_pose: np.ndarray, entity_xy: np.ndarray) -> np.ndarray:
    """Approach-avoidance 'move': Euclidean distance from the agent to the entity (metres).

    Parameters
    ----------
    agent_pose : ndarray, shape (..., 3)
        The agent's floor pose (x, y, theta) in metres and radians.
    entity_xy : ndarray, shape (..., 2) or (..., 3)
        The entity's position on the floor in metres (a pose's heading is ignored).

    Returns
    -------
    ndarray, shape (...)
        The distance in metres: high far, low close.

    Notes
    -----
    Appendix C.1 'Approach-Avoidance metrics', the 'motion' metric.
    """
    return floor_distance(agent_pose, entity_xy)


def aa_look(agent_pose: np.ndarray, entity_xy: np.ndarray) -> np.ndarray:
    """Approach-avoidance 'look': dot(unit vector agent -> entity, agent's heading), in [-1, 1].

    Parameters
    ----------
    agent_pose : ndarray, shape (..., 3)
        The agent's floor pose (x, y, theta) in metres and radians.
    entity_xy : ndarray, shape (..., 2) or (..., 3)
        The entity's position on the floor in metres.

    Returns
    -------
    ndarray, shape (...)
        a_ij = dot(u, w), 1 looking at the entity, -1 facing away; 0 when the
        agent stands on the entity's centre.

    Notes
    -----
    Appendix C.1 'Approach-Avoidance metrics', the 'look-at' metric.
    """
    agent_pose = np.asarray(agent_pose, dtype=float)
    d = np.asarray(entity_xy, dtype=float)[..., :2] - agent_pose[..., :2]
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.where(norm > 0, norm, 1.0)
    return (u * heading_vector(agent_pose[..., 2])).sum(axis=-1)


def joint_attention(pose_i: np.ndarray, pose_j: np.ndarray, entity_xy: np.ndarray) -> np.ndarray:
    """JA_{ijk} = a_{ik} a_{jk}: the product of both agents' look-at metrics.

    Parameters
    ----------
    pose_i : ndarray, shape (..., 3)
        Agent i's floor pose in metres and radians.
    pose_j : ndarray, broadcastable with ``pose_i``
        Agent j's floor pose.
    entity_xy : ndarray, shape (..., 2) or (..., 3)
        Entity k's position on the floor in metres.

    Returns
    -------
    ndarray, the broadcast leading shape
        ja_ijk in [-1, 1].

    Notes
    -----
    Appendix C.2 'Joint Attention metrics': ja_ijk = a_ik a_jk (``aa_look``).
    """
    return aa_look(pose_i, entity_xy) * aa_look(pose_j, entity_xy)


def mean_joint_attention(pose_i: np.ndarray, others: np.ndarray, entity_xy: np.ndarray) -> np.ndarray:
    """JA of agent i with several others on k: the mean of JA_{ijk} over the others j (poses (J, 3)).

    Parameters
    ----------
    pose_i : ndarray, shape (3,)
        Agent i's floor pose in metres and radians.
    others : array_like, shape (J, 3)
        The poses of the J other agents.
    entity_xy : ndarray, shape (2,) or (3,)
        Entity k's position on the floor in metres.

    Returns
    -------
    ndarray, shape ()
        The mean of ja_ijk over j, in [-1, 1].

    Notes
    -----
    Appendix C.2 'Joint Attention metrics' has one other agent; with one, this
    is JA_{ijk} itself.
    """
    return joint_attention(pose_i, np.asarray(others, dtype=float), entity_xy).mean(axis=-1)
