"""``--params model:MODEL_DIR|shipped:HEAD``: SUMO's background agents driven with BehaviorNet's parameters.

The closed loop asks a parameter source once, when SUMO's vehicle types are written, so the prediction is the one at
the scenario's first anchor: at step 0 where the scenario has 2 s of logged History, else at t = 2 s (a log without
History gives the model its own first 2 s, which SUMO then re-simulates: the model sees less of the log than a log
fit, which sees all of it). City and log heads give every agent the predicted world's parameters; the agent head
gives each agent present at that anchor its own prediction and the others the anchor's median.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from cosim.core.params import IDMParams
from cosim.core.scenario import Scenario


@lru_cache(maxsize=4)
def loaded_model(spec: str):
    """A model loaded once per process (a sweep asks for every scenario of a run)."""
    from cosim.learning.predict import load_model

    return load_model(spec)


@dataclass(frozen=True)
class ModelSource:
    spec: str

    def params_for(self, scenario: Scenario, agent_ids: Sequence[str], time: float = 0.0) -> dict[str, IDMParams]:
        from cosim.learning.predict import predict_samples
        from cosim.learning.samples import scenario_samples

        model = loaded_model(self.spec)
        first = scenario_samples(scenario, model.settings)[0]
        anchor = predict_samples(model, [first])[0]
        world = IDMParams.from_dict(anchor["params"])
        own = anchor.get("agents", {})
        return {a: IDMParams.from_dict(own[a]) if a in own else world for a in agent_ids}

    def notes(self, scenario: Scenario) -> tuple[str, ...]:
        return ()

    def input_files(self) -> tuple[Path, ...]:
        from cosim.learning.predict import resolve

        folder = resolve(self.spec)
        return (folder / "model.json", folder / "model.pt")

    @staticmethod
    def read(text: str) -> ModelSource:
        loaded_model(text)  # a bad model is refused when the source is named, not in the middle of a run
        return ModelSource(text)
