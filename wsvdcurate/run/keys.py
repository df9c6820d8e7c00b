"""What each cached result depends on: the digests of the settings (and model files) behind it.

A result whose key differs from the run's is redone, so a rerun with a changed threshold redoes
only the units that depend on it (docs/architecture.md has the table).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import __version__
from ..fold import shot_overrides, video_override
from ..manifest import Override
from ..recipe import FramesConfig, Recipe
from ..video import sha256_file


def digest(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def flow_identity(recipe: Recipe) -> dict[str, Any]:
    """The flow settings and, for a model file, its content hash: a changed model redoes shots."""
    return {"spec": recipe.flow.backend, **_model_hash(recipe.flow.backend, "model_sha256")}


def _model_hash(spec: str, key: str) -> dict[str, str]:
    name, _, model = spec.partition(":")
    if name == "onnx" and Path(model).is_file():
        return {key: sha256_file(Path(model))}
    return {}


@dataclass(frozen=True)
class Keys:
    """What each cached result depends on. The decode pass: format (with the eye order, voted on
    with the disparity flow), shots, letterbox. A shot's
    checks: those and the shot filters, stereo checks and flow (so a recipe that changes only
    how frames are kept, such as preview.toml's stride, reuses them), and the valid mask its
    review pictures show where it is not the default. Frames and whole shots:
    all of the recipe, and the content of each model file it names."""

    analysis: str
    checks: str
    shots: str
    video: str

    @classmethod
    def of(cls, recipe: Recipe) -> Keys:
        data = recipe.keyed_dump()
        flow = flow_identity(recipe)
        # The eye order is voted on with the disparity backend, so the decode pass depends on it.
        analysis = digest([__version__, data["stereo_format"], data["shots"], data["letterbox"],
                           data["flow"], flow])
        # The check pictures the valid mask an EXR holds (`[frames] valid`); the default's adds
        # nothing, so the checks cached before it counted are reused.
        valid = recipe.frames.valid
        # [origin] too (its weights are the package's, so __version__ above stands for them)
        checks = digest([analysis, data["brightness"], data["text"], data["rectify"],
                         data["stereo_checks"], data["origin"], data["flow"], flow,
                         *([valid] if valid != FramesConfig().valid else [])])
        # The static check's flow, where it is a model file: its hash too (a recipe without
        # one keeps the key it had before it counted).
        temporal = _model_hash(recipe.frames.temporal_flow.backend, "temporal_model_sha256")
        shots = digest([analysis, data, flow, *([temporal] if temporal else [])])
        return cls(analysis=analysis, checks=checks, shots=shots, video=shots)

    def of_video(self, overrides: list[Override]) -> Keys:
        """The keys of one video's units: the eye order it is worked with (a manual swap_eyes
        redoes its shots) is part of what its checks and frames depend on."""
        entry = video_override(overrides)
        if entry is None or entry.verdict != "swap_eyes":
            return self
        return Keys(analysis=self.analysis, checks=digest([self.checks, "swap_eyes"]),
                    shots=digest([self.shots, "swap_eyes"]), video=self.video)

    def of_clip(self, clip: range | None) -> Keys:
        """The keys of a clip's units: which of its frames are used is part of what its
        decode pass, checks and frames depend on (a video used whole keeps its keys). The
        manifest's `recipe_hash` (`video`) stays the recipe's."""
        if clip is None:
            return self
        frames = ["frames", clip.start, clip.stop]
        return Keys(analysis=digest([self.analysis, frames]),
                    checks=digest([self.checks, frames]), shots=digest([self.shots, frames]),
                    video=self.video)

    def shot(self, overrides: list[Override], index: int) -> str:
        """A finished shot's key: a manual verdict decides whether its frames exist."""
        entry = shot_overrides(overrides).get(index)
        return self.shots if entry is None else digest([self.shots, entry.verdict])
