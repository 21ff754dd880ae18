"""Thin shells that wire the pcm_lib core to the world, in layers (docs/architecture.md).

``runtime`` (the bus, the service lifecycle, processes, the launcher, the
recorder, credentials) carries the services: ``world``, ``perception``,
``agent`` and ``cozmo_gateway`` (physical robots).  ``science`` (experiments,
statistics, sweeps), ``ui`` (the pages) and ``tools`` (inspection, replay,
Foxglove) use them; ``cli`` is the ``pcm`` command over all of it.
"""
