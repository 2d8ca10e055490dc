"""hexapod.planner: not implemented yet (see the project's issues)."""
