"""Environments: the tabular model the engine learns on (``tabular.TabularEnv``: outcome tables,
starts, the expert's actions) and where it comes from: the thin-wall maze (``maze``, its file
formats ``maze_formats`` and generators ``maze_generators``) or a Gymnasium task (``gym_tasks``).
"""
