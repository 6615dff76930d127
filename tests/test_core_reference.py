"""The compiled kernel against the plain-Python reference step (tirl_core.reference), step for step."""

import numpy as np
import pytest

from tirl_core.config import load_config
from tirl_core.reference import python_steps
from tirl_core.runner import Engine

SMALL = ["maze.size=12", "teachers.0.zones.0.edge=4"]
READINGS = {
    "default": [],
    "literal": ["reading.td_gate=abs", "reading.no_feedback=zero", "reading.wrong_instruction=random"],
    "s_prev-nogate": ["reading.trust_state=s_prev", "reading.td_gate=none"],
    "no-teacher": ["teachers=[]"],
}


@pytest.mark.parametrize("reading", sorted(READINGS))
@pytest.mark.parametrize("seed", [0, 5])
def test_kernel_matches_python_reference(reading, seed):
    cfg = load_config("exp3", sets=SMALL + READINGS[reading], sparsity=0.6, seed=seed)
    compiled, plain = Engine.build(cfg), Engine.build(cfg)
    actions_compiled, actions_plain = [], []
    for episode in range(15):
        for eng in (compiled, plain):
            eng.arrays["behaviour"][:] = eng.teachers.behaviours(episode)
        written, ended = compiled.step()
        assert ended
        actions_compiled += compiled.out["action"][:written].tolist()
        actions_plain += python_steps(plain, 10**7)
    assert actions_compiled == actions_plain
    for name in ("v", "prefs", "pi", "h", "h_dist", "trust", "rb_i", "ctx", "rng"):
        np.testing.assert_allclose(compiled.arrays[name].astype(float), plain.arrays[name].astype(float),
                                   rtol=0, atol=1e-12, err_msg=name)
