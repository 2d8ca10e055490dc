"""hexapod.hil: not implemented yet (see the project's issues)."""
