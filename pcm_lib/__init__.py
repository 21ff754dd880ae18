"""pcm_lib: the pure model of Projective Consciousness Model agents.

``pcm_lib.run(scenario, condition, seed)`` runs one condition in process and
returns a ``Trajectory`` (``Trajectory.to_pandas()`` for a table); the
PettingZoo environment is ``pcm_lib.env.parallel_env``.  Both are imported on
first use, so ``import pcm_lib.topics`` stays light.
"""

__all__ = ["run", "Trajectory"]


def __getattr__(name: str):
    if name in __all__:
        from . import trajectory

        return getattr(trajectory, name)
    raise AttributeError(f"module 'pcm_lib' has no attribute {name!r}")
