"""`strainwatch demo`: a whole simulated tensile test, no hardware (configs/demo.yaml)."""
from __future__ import annotations

from daemon.commands.run import add_sink_options, start


def register(sub) -> None:
    p = sub.add_parser("demo", help="run a simulated tensile test end to end (no hardware needed)")
    add_sink_options(p)

    def _demo(args) -> int:
        from daemon.config import bundled_config_path

        return start(bundled_config_path("demo"), args)

    p.set_defaults(func=_demo)
