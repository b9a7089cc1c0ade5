"""One module per experiment; importing this package registers them all
(:mod:`dadt_ros.dadt.experiments.registry`). To add one: a module here with ``plan``,
``report_section`` and its ``register(Experiment(...))`` line, and its import below."""

from dadt_ros.dadt.experiments.studies import (
    ablation,
    continual,
    figures,
    height,
    keep_dadt,
    keep_lr,
    lambdas,
    real,
    real_folds,
    real_test,
    semi,
    table1,
    table1_keep,
)

__all__ = [
    "ablation",
    "continual",
    "figures",
    "height",
    "keep_dadt",
    "keep_lr",
    "lambdas",
    "real",
    "real_folds",
    "real_test",
    "semi",
    "table1",
    "table1_keep",
]
