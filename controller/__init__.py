"""hexapod.controller: not implemented yet (see the project's issues)."""
