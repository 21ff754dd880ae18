"""The run's machinery: the bus, the service base and lifecycle, the process that serves one service, the launcher that supervises a run, the recorder and the run's credentials."""
