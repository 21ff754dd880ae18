"""Behavioural metrics (Appendix 'Behavioural metrics and data analysis')."""

from __future__ import annotations

import numpy as np

from .geometry import floor_distance, heading_vector


def aa_move(agent_pose: np.ndarray, entity_xy: np.ndarray) -> np.ndarray:
    """Approach-avoidance 'move': Euclidean distance from the agent to the entity (metres)."""
    return floor_distance(agent_pose, entity_xy)


def aa_look(agent_pose: np.ndarray, entity_xy: np.ndarray) -> np.ndarray:
    """Approach-avoidance 'look': dot(unit vector agent -> entity, agent's heading), in [-1, 1]."""
    agent_pose = np.asarray(agent_pose, dtype=float)
    d = np.asarray(entity_xy, dtype=float)[..., :2] - agent_pose[..., :2]
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.where(norm > 0, norm, 1.0)
    return (u * heading_vector(agent_pose[..., 2])).sum(axis=-1)


def joint_attention(pose_i: np.ndarray, pose_j: np.ndarray, entity_xy: np.ndarray) -> np.ndarray:
    """JA_{ijk} = a_{ik} a_{jk}: the product of both agents' look-at metrics."""
    return aa_look(pose_i, entity_xy) * aa_look(pose_j, entity_xy)


def mean_joint_attention(pose_i: np.ndarray, others: np.ndarray, entity_xy: np.ndarray) -> np.ndarray:
    """JA of agent i with several others on k: the mean of JA_{ijk} over the others j (poses (J, 3)).

    The paper has one other; with one, this is JA_{ijk} itself.
    """
    return joint_attention(pose_i, np.asarray(others, dtype=float), entity_xy).mean(axis=-1)
