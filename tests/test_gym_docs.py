"""docs/gymnasium.md runs as written: its python blocks in order in one namespace, its console
commands through the installed `tirl`, all in an empty folder."""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "gymnasium.md"
BLOCK = re.compile(r"```(python|console)\n(.*?)```", re.S)


def test_the_gymnasium_guide_runs(tmp_path, monkeypatch):
    blocks = BLOCK.findall(DOC.read_text())
    assert [kind for kind, _ in blocks].count("python") >= 4 and any(kind == "console" for kind, _ in blocks)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "docs_gymnasium"}
    tirl = Path(sys.executable).with_name("tirl")
    env = {**os.environ, "CI": "1"}
    for kind, code in blocks:
        if kind == "python":
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                exec(compile(code, str(DOC), "exec"), namespace)
            assert out.getvalue().strip(), f"a python block printed nothing:\n{code}"
            continue
        for line in code.splitlines():
            assert line.startswith("$ tirl "), line
            done = subprocess.run([str(tirl), *shlex.split(line[len("$ tirl "):])], capture_output=True, text=True,
                                  env=env, timeout=300)
            assert done.returncode == 0, (line, done.stderr[-2000:])
    runs = subprocess.run([str(tirl), "runs", "--out", "runs"], capture_output=True, text=True, env=env).stdout
    for experiment in ("exp3-FrozenLake-v1", "exp1-CliffWalking-v1", "exp1-Taxi-v4", "exp1"):
        assert experiment in runs, runs
