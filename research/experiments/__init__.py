"""``dadt experiment``: the DADT paper's experiments as resumable cells and a markdown report.

:mod:`.protocol` holds every constant, :mod:`.targets` the frames, :mod:`.cells` one finetune and
evaluation, :mod:`.registry` the experiments by name, :mod:`.studies` one module per experiment
(its plan and its report section), :mod:`.plans` and :mod:`.tables` what several of them share,
:mod:`.figure_run` the feature figures, :mod:`.report` aggregation and markdown,
:mod:`.runner` the loop.
"""
