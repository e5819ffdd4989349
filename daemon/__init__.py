"""The strainwatch daemon: config, threads and queues, sinks, replay, command line."""
