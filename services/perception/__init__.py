"""The perception service: ground truth to each agent's observation, by the visibility rule of ``pcm_lib.visibility``."""
