"""One module per simulated task (DESIGN §6)."""
