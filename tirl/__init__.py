"""tirl: the command, the composition root of the workbench.

The only package that may import every room (``tirl_core``, ``tirl_logging``, ``tirl_report``): it picks
the concrete sinks, the executor and the report for each subcommand. Nothing imports it.
``python -m tirl`` is the ``tirl`` command.
"""
