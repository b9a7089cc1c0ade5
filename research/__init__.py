"""The DADT paper's experiments, studies, reports and figures: research code on top of dadt_ros.

Not installed with the package (``setup.py`` packages ``dadt_ros`` only): it is imported from
the checkout root and uses :mod:`dadt_ros` as any user would. ``dadt experiment`` runs it
(:mod:`dadt_ros.commands.experiment` finds it in a checkout). What it needs beyond the package
is in ``research/requirements.txt``.

- :mod:`research.experiments` the experiments as resumable cells, a registry of studies
  (``research/experiments/studies/<name>.py``, each found by being there) and the report;
- :mod:`research.features` object features of a model on frames (the figures' input);
- :mod:`research.figures` the UMAP and context-similarity figures.
"""
