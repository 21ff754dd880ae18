"""The world service: the authority on the scene and the clock, around ``pcm_lib.world``; and ``robots``, the physical bodies as the world (or a replay) drives them."""
