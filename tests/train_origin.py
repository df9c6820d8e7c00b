"""Trains the origin cues' weights (wsvdcurate/stages/origin/weights.json) and reports them.

    python tests/train_origin.py [--write]

The training set: the native pairs of the shared test data and conversions of each made every
way converters work (`conversions.py`). The model: a logistic regression over the standardised
cues (numpy, Newton's method with an L2 penalty). Reported: the leave-one-scene-out confusion on
that set (a scene's native and its conversions held out together), and the final model's
verdicts on the real converters' outputs, which it never sees. `--write` writes the weights.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
from conversions import Labelled, conversions, native_pairs, real_converted, working

from wsvdcurate.recipe import Recipe
from wsvdcurate.stages.origin.cues import CUES, measure_cues
from wsvdcurate.stages.origin.model import WEIGHTS, Model, transformed
from wsvdcurate.stages.rectify import Correction, rectify_shot
from wsvdcurate.stages.stereo_checks import compute_disparity

TRANSFORM = {"copy_residual": "log", "band_share": "log", "range_share": "log",
             "vertical_residual_px": "log"}
PENALTY = 1.0  # L2 on the coefficients, against the handful of scenes there are


def measured(pairs: list[Labelled]) -> list[dict[str, float | None]]:
    """Each pair's cues as a run measures them: its right view rectified (the default
    `[rectify]`) before the disparity, the rectification's residual before correction."""
    from conversions import default_backend

    cfg = Recipe()
    backend = default_backend()
    out = []
    for pair in pairs:
        grey = (cv2.cvtColor(pair.left, cv2.COLOR_RGB2GRAY),
                cv2.cvtColor(pair.right, cv2.COLOR_RGB2GRAY))
        rectification, _ = rectify_shot([grey], cfg.rectify)
        correction = Correction.of(rectification)
        right = correction.apply(pair.right) if correction is not None else pair.right
        disp = compute_disparity(pair.left, right, backend, cfg.stereo_checks.lr_tolerance_px)
        out.append(measure_cues(pair.left, right, disp, rectification))
    return out


def matrix(cues: list[dict[str, float | None]]) -> np.ndarray:
    """Rows of transformed cues, NaN where a cue was not measured."""
    return np.array([[np.nan if c.get(name) is None else transformed(c[name], TRANSFORM.get(name))
                      for name in CUES] for c in cues], dtype=np.float64)


def fit(x: np.ndarray, y: np.ndarray, penalty: float = PENALTY) -> Model:
    mean = np.nanmean(x, axis=0)
    scale = np.nanstd(x, axis=0) + 1e-6
    z = np.nan_to_num((x - mean) / scale)
    design = np.hstack([np.ones((len(z), 1)), z])
    # class weights: each class counts as much as the other
    weight = np.where(y == 1, 0.5 / y.mean(), 0.5 / (1 - y.mean()))
    beta = np.zeros(design.shape[1])
    ridge = penalty * np.eye(design.shape[1])
    ridge[0, 0] = 0.0
    for _ in range(50):
        p = 1 / (1 + np.exp(-design @ beta))
        gradient = design.T @ (weight * (p - y)) + ridge @ beta
        hessian = design.T @ (design * (weight * p * (1 - p))[:, None]) + ridge
        step = np.linalg.solve(hessian, gradient)
        beta -= step
        if np.abs(step).max() < 1e-8:
            break
    return Model(CUES, dict(TRANSFORM), tuple(float(v) for v in mean),
                 tuple(float(v) for v in scale), tuple(float(v) for v in beta[1:]),
                 float(beta[0]))


def dataset() -> tuple[list[Labelled], list[dict[str, float | None]]]:
    natives = native_pairs()
    pairs = [working(p) for p in natives] + conversions(natives)
    return pairs, measured(pairs)


def scene(pair: Labelled) -> str:
    return pair.name.split("/")[0].split("@")[0]


def held_out_scores(pairs: list[Labelled], cues: list[dict[str, float | None]]) -> list[float]:
    """Each pair's score by a model trained without its scene."""
    x, y = matrix(cues), np.array([p.converted for p in pairs], dtype=np.float64)
    scenes = np.array([scene(p) for p in pairs])
    scores = [0.0] * len(pairs)
    for name in sorted(set(scenes)):
        model = fit(x[scenes != name], y[scenes != name])
        for i in np.flatnonzero(scenes == name):
            scores[i] = model.score(cues[i])
    return scores


def confusion(pairs: list[Labelled], scores: list[float], threshold: float) -> dict[str, list]:
    """Per way (native, or a way of converting): pairs judged converted, and the total."""
    table: dict[str, list] = {}
    for pair, score in zip(pairs, scores, strict=True):
        row = table.setdefault(pair.way, [0, 0])
        row[0] += score > threshold
        row[1] += 1
    return table


def model_json(model: Model) -> str:
    return json.dumps({"features": list(model.features), "transform": model.transform,
                       "mean": [round(v, 6) for v in model.mean],
                       "scale": [round(v, 6) for v in model.scale],
                       "coef": [round(v, 6) for v in model.coef],
                       "intercept": round(model.intercept, 6),
                       "trained_by": "tests/train_origin.py"}, indent=1) + "\n"


def main(write: bool) -> None:
    threshold = Recipe().origin.threshold
    pairs, cues = dataset()
    scores = held_out_scores(pairs, cues)
    print(f"leave-one-scene-out, threshold {threshold}:")
    for way, (hit, total) in confusion(pairs, scores, threshold).items():
        print(f"  {way:18s} judged converted {hit}/{total}")
    y = np.array([p.converted for p in pairs], dtype=np.float64)
    model = fit(matrix(cues), y)
    print("coefficients:", dict(zip(model.features, np.round(model.coef, 3), strict=True)))
    real = real_converted()
    for pair, c in zip(real, measured(real), strict=True):
        print(f"  {pair.name:34s} {pair.way:20s} score {model.score(c):.3f}")
    for pair, s in zip(pairs, scores, strict=True):
        if not pair.converted:
            print(f"  {pair.name:34s} native held-out score {s:.3f}")
    if write:
        Path(WEIGHTS).write_text(model_json(model), encoding="utf-8")
        print(f"wrote {WEIGHTS}")


if __name__ == "__main__":
    main("--write" in sys.argv[1:])
