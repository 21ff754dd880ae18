"""The world service: the authority on the scene and the clock, around ``pcm_lib.world`` (``service``);
``physical``, the agents that are robots as the world moves them; and ``robots``, the physical bodies as
the world (or a replay) drives them."""
