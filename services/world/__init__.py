"""The world service: the authority on the scene and the clock, around ``pcm_lib.world``."""
