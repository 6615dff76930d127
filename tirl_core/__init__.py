"""tirl_core: the TIRL engine (maze, simulated teachers, actor-critic with replay, H, trust)."""

from .config import ConfigError, RunConfig, load_config
from .runner import MemorySink, NullSink, RunResult, run, run_id_for

__all__ = ["ConfigError", "RunConfig", "load_config", "MemorySink", "NullSink", "RunResult", "run", "run_id_for"]
__version__ = "0.1.0"
