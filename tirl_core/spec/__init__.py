"""The spec: what every room agrees on, with numpy only (no numba, no engine).

- ``records``: the step record's columns, action names and moves, behaviour codes, counter names,
  reading variants and their labels, the palettes and trust codes;
- ``config``: the config tree (dataclasses whose fields carry their doc and bounds, ``fields``), its
  validation and ``load_config``; ``text``: reading TOML and ``--set`` values; ``error_config``: a
  teacher's error-model table; ``toml_file``: a config written back as TOML; ``config_docs``:
  docs/config.md; ``presets/``: the paper's experiments;
- ``maze_file``: the maze file formats' bounds and the size a file describes;
- ``signal_log``: the record of a person's signals (the Teach view, the store and the report read it).
"""
