"""The simulated-dataset cache under its former path, for ``dadt/experiments/targets.py`` until
that module moves to ``research/`` (issue 23): :mod:`dadt_ros.sim.cache` holds it now.

Importing the simulator from ``data`` is the one package loop that ``test/test_layers.py``
allows (``ALLOWED_EDGES``); this module and that entry go together.
"""

from dadt_ros.sim.cache import SimRecipe, ensure_simulated

__all__ = ["SimRecipe", "ensure_simulated"]
