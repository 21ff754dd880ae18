"""Tools on finished or live runs: inspection, replay, Foxglove export."""
