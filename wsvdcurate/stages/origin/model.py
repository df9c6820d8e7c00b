"""The weights that combine the cues into one score: a logistic regression trained on native
stereo and on conversions made of it (`tests/train_origin.py`), shipped as `weights.json`.

Each cue enters as (value - mean) / scale; a cue not measured takes the training mean (it adds
nothing either way). Some cues enter through a transform (`log`: their ratios span decades).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path

WEIGHTS = Path(__file__).with_name("weights.json")


@dataclass(frozen=True)
class Model:
    features: tuple[str, ...]
    transform: dict[str, str]
    mean: tuple[float, ...]
    scale: tuple[float, ...]
    coef: tuple[float, ...]
    intercept: float

    def inputs(self, cues: dict[str, float | None]) -> list[float]:
        """The standardised inputs of the cues (a missing cue: 0, the training mean)."""
        out = []
        for name, mean, scale in zip(self.features, self.mean, self.scale, strict=True):
            value = cues.get(name)
            out.append(0.0 if value is None else (transformed(value, self.transform.get(name))
                                                   - mean) / scale)
        return out

    def contributions(self, cues: dict[str, float | None]) -> dict[str, float]:
        """Each cue's push on the log-odds of `converted` (positive: towards converted)."""
        return {name: c * x for name, c, x in zip(self.features, self.coef, self.inputs(cues),
                                                  strict=True)}

    def score(self, cues: dict[str, float | None], prior: float = 0.0) -> float:
        """The probability that the pair is converted, 0-1; `prior`, log-odds added (other
        evidence than the views')."""
        logit = self.intercept + prior + sum(self.contributions(cues).values())
        return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, logit))))


def transformed(value: float, transform: str | None) -> float:
    if transform == "log":
        return math.log(max(value, 1e-4))
    return value


@cache
def load_model(path: Path = WEIGHTS) -> Model:
    data = json.loads(path.read_text(encoding="utf-8"))
    return Model(tuple(data["features"]), dict(data.get("transform", {})),
                 tuple(data["mean"]), tuple(data["scale"]), tuple(data["coef"]),
                 float(data["intercept"]))
