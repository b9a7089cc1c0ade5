"""``dadt bringup`` without ROS 2 launch: the nodes, a bag replay and the recorder as separate
processes on one graph, then a summary.

- :mod:`~dadt_ros.bringup.processes`: starting, logging and stopping the child processes;
- :mod:`~dadt_ros.bringup.graph`: what the graph says: which children are ready (their
  publishers, subscriptions and services), ``/diagnostics``, the adaptation status and updates;
- :mod:`~dadt_ros.bringup.summary`: the report, from those facts only;
- :mod:`~dadt_ros.bringup.run`: the sequence.

This layer sits above ``nodes`` (it runs them) and below ``commands`` (which parse options).
"""

from dadt_ros.bringup.run import BringupError, BringupOptions, run_bringup

__all__ = ["BringupError", "BringupOptions", "run_bringup"]
