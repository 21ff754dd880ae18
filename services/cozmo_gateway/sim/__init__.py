"""A simulated Cozmo: its body (``drive``), its camera (``camera``), both as the robot reaches them
(``hardware``), its image encoding (``minigray``), the robot's side of pycozmo's UDP protocol (``link``: the
frames; ``protocol``: what it says and does) and the robot on loopback that runs them (``fake_robot``); it
depends on the robot core, never the reverse."""
