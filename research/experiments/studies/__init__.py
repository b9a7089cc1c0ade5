"""One module per experiment; importing this package registers them all
(:mod:`research.experiments.registry`).

To add one: a module here with ``plan``, ``report_section`` and its ``register(Experiment(...))``
line. Every module of this package is imported below, so nothing else is edited; its
``position`` orders it in ``all`` and in the report.
"""

import importlib
import pkgutil

#: The study modules, by name (sorted: the registry orders them by ``position``).
__all__ = sorted(
    info.name for info in pkgutil.iter_modules(__path__) if not info.name.startswith("_")
)

for _name in __all__:
    importlib.import_module(f"{__name__}.{_name}")
