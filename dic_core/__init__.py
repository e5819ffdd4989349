"""strainwatch: measurement science — pure functions over numpy arrays; no I/O, threads or global state."""
