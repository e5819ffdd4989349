"""strainwatch device drivers (cameras, load sources, triggers) and their simulated twins."""
