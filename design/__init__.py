"""hexapod.design: not implemented yet (see the project's issues)."""
