"""hexapod.cli: the hexapod command."""
