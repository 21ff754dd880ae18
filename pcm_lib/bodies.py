"""Bodies: the space an entity occupies (Model > General settings: X_e in R^3).

A body is a closed triangle mesh in its own frame (metres, resting on the floor
z = 0, centred on its pose in x, y), built or loaded with trimesh and then kept
as plain arrays, because the planner's hot path must not call trimesh per node.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

#: Anki Cozmo's body, as a bounding box (length x width x height, metres).
COZMO_SIZE_M = (0.10, 0.06, 0.07)
#: Cozmo's light cubes.
CUBE_EDGE_M = 0.044


@dataclass(frozen=True, eq=False)
class Body:
    """A rigid, closed mesh with the derived quantities the model needs."""

    name: str
    vertices: np.ndarray  # (V, 3) metres, body frame
    faces: np.ndarray  # (F, 3) int, outward winding
    triangles: np.ndarray = field(init=False)  # (F, 3, 3)
    centroid: np.ndarray = field(init=False)  # (3,) volume centroid, body frame
    volume_m3: float = field(init=False)
    footprint_radius_m: float = field(init=False)  # disc used for collisions
    core_radius_m: float = field(init=False)  # disc that hides what is behind it

    def __post_init__(self) -> None:
        vertices = np.ascontiguousarray(self.vertices, dtype=float)
        faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        if not mesh.is_watertight:
            raise ValueError(f"body {self.name!r}: mesh is not closed (watertight)")
        if not mesh.is_winding_consistent:
            raise ValueError(f"body {self.name!r}: mesh winding is inconsistent")
        if mesh.volume <= 0:
            raise ValueError(f"body {self.name!r}: faces must wind outward (volume {mesh.volume:.3g} <= 0)")
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "triangles", vertices[faces])
        object.__setattr__(self, "centroid", np.asarray(mesh.center_mass, dtype=float))
        object.__setattr__(self, "volume_m3", float(mesh.volume))
        object.__setattr__(self, "footprint_radius_m", float(np.hypot(vertices[:, 0], vertices[:, 1]).max()))
        half = np.abs(vertices[:, :2]).max(axis=0)
        object.__setattr__(self, "core_radius_m", float(half.min()))

    @classmethod
    def from_trimesh(cls, name: str, mesh: trimesh.Trimesh) -> "Body":
        """Use any closed mesh; it is moved to rest on the floor, centred in x, y."""
        mesh = mesh.copy()
        lo, hi = mesh.bounds
        mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
        return cls(name, np.asarray(mesh.vertices), np.asarray(mesh.faces))

    @classmethod
    def load(cls, name: str, path: str) -> "Body":
        mesh = trimesh.load(path, force="mesh")
        return cls.from_trimesh(name, mesh)

    def to_trimesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)


def box_body(name: str, extents_m: tuple[float, float, float]) -> Body:
    """A box resting on the floor (x = length along the heading)."""
    return Body.from_trimesh(name, trimesh.creation.box(extents=extents_m))


def cozmo_body(name: str = "cozmo") -> Body:
    """The robot as its bounding box (the paper's agents are Cozmo robots)."""
    return box_body(name, COZMO_SIZE_M)


def cube_body(name: str = "cube") -> Body:
    """A 44 mm light cube."""
    return box_body(name, (CUBE_EDGE_M,) * 3)
