"""Optional dependencies: a command that needs one says so in one line, exit 2.

The base install is what the service on a vehicle needs (``run``, ``check-config``,
``map`` without ``--out``). The simulation, the plots and ``map --out`` need the ``sim``
extra. Every command that needs it calls :func:`require_sim_extra` before importing
anything from it, so a base install never shows an import traceback.
"""

from __future__ import annotations

import importlib.util
import sys

# The top-level packages the ``sim`` extra adds that the code imports: numpy for the
# vehicle models, scenarios and traces, matplotlib for every plot.
SIM_EXTRA_MODULES: tuple[str, ...] = ("numpy", "matplotlib")
# The same exit code as a usage or configuration error: a restart cannot fix either.
EXIT_MISSING_EXTRA = 2


def missing_sim_modules() -> list[str]:
    """List the modules of the ``sim`` extra that this interpreter cannot import, in order."""
    # find_spec looks the package up without importing it (matplotlib takes ~0.5 s).
    return [m for m in SIM_EXTRA_MODULES if importlib.util.find_spec(m) is None]


def require_sim_extra(command: str) -> int | None:
    """None when the ``sim`` extra is installed; else print one line and return 2.

    ``command`` is how the user called it, e.g. ``"sim"`` or ``"map --out"``.
    """
    missing = missing_sim_modules()
    if not missing:
        return None
    print(f"asr-gateway {command}: needs the simulation extra: "
          f"pip install 'asr-gateway[sim]' (missing: {', '.join(missing)})", file=sys.stderr)
    return EXIT_MISSING_EXTRA
