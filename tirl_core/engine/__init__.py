"""The engine: everything numba compiles and what drives it.

``kernel`` (the step loop and its update rules, with the random stream ``splitmix`` and the teachers'
signals ``teacher_signals`` compiled in), ``runner`` (a run from a config into a sink), ``stopping``
(when training stops, and with which outcome: one rule for a run and a Session), ``session``
(the same engine step by step, for callers that give the signals), ``teach_session`` (a person
teaching through a Session) and ``gym_env`` (the engine behind Gymnasium's API: ``tirl/Maze-v0``).
"""
