"""Experiments: grids of runs. ``sweep`` (a grid's points, run on any executor in ``executors/``,
resumable), ``reproduce`` (the paper's grid) and ``teacher_suite`` (every error model against trust),
``progress`` (the progress line of a run, a sweep and a reproduction).
"""
