"""Run folders written before the agent was split by role still load: their pickles name the old modules.

``MOVED_MODULES`` maps each old module path to its place now; ``torch_load(path, **kw)`` is ``torch.load`` with
an unpickler that looks classes up there. Checkpoints (``ppo.checkpoint``) and study states (``sea_lab``)
are read through it.
"""

from __future__ import annotations

import pickle
import types
from pathlib import Path
from typing import Any

MOVED_MODULES: dict[str, str] = {
    "sea_agent.reward": "sea_task.reward",
    "sea_agent.trajectory": "sea_task.trajectory",
    **{f"sea_agent.{m}": f"sea_agent.ppo.{m}" for m in
       ("learner", "fused", "losses", "models", "buffer", "schedule", "policy", "checkpoint", "metrics")},
    **{f"sea_agent.{m}": f"sea_agent.control.{m}" for m in ("pid", "dob", "baselines")},
    **{f"sea_agent.{m}": f"sea_agent.sim.{m}" for m in ("env", "inprocess", "stacked", "scenarios")},
    **{f"sea_agent.{m}": f"sea_agent.nodes.{m}" for m in
       ("control_node", "trainer_node", "evaluate_node", "pid_node", "episode")},
    **{f"sea_agent.{m}": f"sea_lab.{m}" for m in
       ("experiment", "study", "study_report", "compare", "tuning", "tune_pid")},
}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if module == "sea_agent.config" and name == "FormulationConfig":
            module = "sea_task.formulation"
        return super().find_class(MOVED_MODULES.get(module, module), name)


def _load(file: Any, **kwargs: Any) -> Any:
    return _Unpickler(file, **kwargs).load()


# What torch.load takes as ``pickle_module``: pickle with the unpickler above.
compat_pickle = types.SimpleNamespace(__name__="sea_agent.moved.compat_pickle", Unpickler=_Unpickler,
                                      load=_load, Pickler=pickle.Pickler, dump=pickle.dump, dumps=pickle.dumps,
                                      HIGHEST_PROTOCOL=pickle.HIGHEST_PROTOCOL)


def torch_load(path: str | Path | Any, **kwargs: Any) -> Any:
    """``torch.load(path, weights_only=False, **kwargs)`` that also reads pickles of the old module paths.

    It runs the full unpickler: only for this project's own files.
    """
    import torch

    return torch.load(path, weights_only=False, pickle_module=compat_pickle, **kwargs)
