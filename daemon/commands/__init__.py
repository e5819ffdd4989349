"""One module per `strainwatch` sub-command; each exposes ``register(subparsers)``.

``register`` adds its parser and sets ``func`` (called with the parsed args; returns an exit code).
"""
