"""The cozmo_gateway service: not built yet (see docs/architecture.md); the pure rules it will wrap live in pcm_lib."""
