"""Thin shells that wire the pcm_lib core to the world: the command line, and the bus services."""
