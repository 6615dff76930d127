"""Simulated teachers as per-state tables (numpy only; the engine compiles what reads them):
``behaviours`` (what each kind of teacher instructs and judges, ``build_teachers``), ``error_models``
(how an erroneous teacher is wrong, and its true per-state correctness) and ``zones`` (where).
"""
