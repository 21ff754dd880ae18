"""The Cozmo gateway (issue 6, in progress): ArUco localisation in a common frame (markers, simcamera, localisation); the pycozmo driver, fake robot and mixed runs are not built yet."""
