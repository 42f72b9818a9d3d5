"""Fit the corner confidence (detect.confidence) on rendered views with truth, and check it.

Every bench view (scripts/bench_detect.py's VIEWS, cached in out/bench_detect/) is detected
with no confidence threshold; each corner's evidence is kept with its distance from its
truth. The logistic model is fitted on every other view of each preset (the first, third,
... in VIEWS) and its calibration is printed on the others (held out): the share of
corners within 0.5 px per confidence bin should match the bin, on every preset. Sigma's
weight is held at 0 (detect.confidence says why). Prints the weights to put in
ConfidenceConfig, and the held-out log loss of the fitted and the present weights; and,
held out per preset, how far corners lie in units of their standard error, detect.
precision's and that of a model fitted to the errors (detect.precision says what that
one did as the adjustment's weights). Changes nothing by itself.

    .venv/bin/python scripts/fit_confidence.py
"""

from __future__ import annotations

import json
import logging
from dataclasses import replace

import numpy as np
from scipy.optimize import minimize

import recon.detect_image as detect_image_module
from detect.confidence import WEIGHT_FIELDS, ConfidenceConfig, evidence, linear_score, weights
from detect.precision import PrecisionConfig, sigma_from_score
from recon.detect_image import DetectConfig, detect_image
from recon.validate import calibration_by_confidence, sigma_check
from scenes.config import load_scene
from scenes.scene import build_scene, corner_truth

# A sibling script: run as scripts/fit_confidence.py, scripts/ is on the path.
from bench_detect import VIEWS, cached_view  # isort: skip

log = logging.getLogger(__name__)


def _samples(preset: str, view: int, config: DetectConfig) -> tuple[np.ndarray, np.ndarray]:
    """Give the evidence (N, 6) of the corners reported in one view and each one's distance
    from its truth (N,), px."""
    scene_config, folder = load_scene(preset)
    scene = build_scene(scene_config, folder)
    path = cached_view(scene, preset, view)
    captured = []
    original = detect_image_module.corner_confidence

    def capture(agreement, residual, contrast, sigma, ratio, found, conf_config):
        x = evidence(agreement, residual, contrast, sigma, ratio, conf_config.max_sigma_px)
        captured.append((x, np.asarray(found, bool)))
        return original(agreement, residual, contrast, sigma, ratio, found, conf_config)

    detect_image_module.corner_confidence = capture
    try:
        result = detect_image(
            path, path.name, scene.camera, scene.design, scene.prior_cam_from_world[view], config
        )
    finally:
        detect_image_module.corner_confidence = original
    obs = result.observations
    if not len(obs) or not captured:
        return np.zeros((0, len(WEIGHT_FIELDS))), np.zeros(0)
    # With no threshold (run's config), the reported corners are those near the pose, in
    # prediction order; those not found (their confidence 0, reported at the prediction)
    # are left out here.
    x, found = captured[-1]
    near = x[:, 1] <= config.max_agreement_px
    x, found = x[near], found[near]
    truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, view)}
    errors, keep = [], []
    for j in range(len(obs)):
        d = truth[(int(obs.row[j]), int(obs.col[j]), int(obs.corner[j]))]
        keep.append(bool(d["visible"]) and bool(found[j]))
        errors.append(
            np.hypot(obs.uv_px[j, 0] - d["u"], obs.uv_px[j, 1] - d["v"]) if keep[-1] else 0
        )
    keep = np.array(keep)
    return x[keep], np.array(errors)[keep]


def fit_logistic(x: np.ndarray, y: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """Give logistic weights (K,) for ``x`` (N, K) and labels ``y`` (N,), by Newton steps."""
    w = np.zeros(x.shape[1])
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-np.clip(x @ w, -50, 50)))
        grad = x.T @ (p - y) + ridge * w
        hess = (x * (p * (1 - p))[:, None]).T @ x + ridge * np.eye(len(w))
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w


def fit_rayleigh(x: np.ndarray, error_px: np.ndarray) -> np.ndarray:
    """Give weights (K,) of log sigma = x w for ``x`` (N, K), by the likelihood of each
    corner's error radius ``error_px`` (N,) under a normal error of sigma px per axis in u
    and v (a Rayleigh distribution: r / sigma^2 exp(-r^2 / 2 sigma^2))."""
    r2 = np.maximum(np.asarray(error_px, float), 1e-4) ** 2

    def cost(w: np.ndarray) -> tuple[float, np.ndarray]:
        log_sigma = x @ w
        inv_var = np.exp(-2.0 * log_sigma)
        # -log likelihood less the constant log r: 2 log sigma + r^2 / (2 sigma^2).
        value = np.sum(2.0 * log_sigma + 0.5 * r2 * inv_var)
        return float(value), x.T @ (2.0 - r2 * inv_var)

    w0 = np.zeros(x.shape[1])
    w0[0] = np.log(0.2)
    return minimize(cost, w0, jac=True, method="BFGS").x


def calibration(p: np.ndarray, y: np.ndarray) -> dict[str, str]:
    """Give, per confidence bin (recon.validate's), the share of its corners within 0.5 px
    and their count, as text."""
    out = {}
    for name, cell in calibration_by_confidence(p, np.asarray(y, bool)).items():
        share = "-" if cell["within_0.5px"] is None else f"{100 * cell['within_0.5px']:.0f} %"
        out[name] = f"{share} of {cell['corners']}"
    return out


def run() -> dict:
    """Give the fitted weights and the calibration, in and out of sample."""
    # Every corner near the pose is reported, so that the evidence captured lines up with
    # the observations, row by row.
    config = replace(DetectConfig(), min_confidence=0.0, max_standard_error_px=np.inf)
    train_x, train_y, test_x, test_y, test_preset = [], [], [], [], []
    for preset, views in VIEWS.items():
        for k, view in enumerate(views):
            x, error = _samples(preset, view, config)
            (train_x if k % 2 == 0 else test_x).append(x)
            (train_y if k % 2 == 0 else test_y).append(error)
            if k % 2:
                test_preset.append(np.full(len(error), preset))
            log.info("%s view %d: %d corners, %.0f %% within 0.5 px", preset, view, len(error),
                     100 * np.mean(error <= 0.5) if len(error) else 0)  # fmt: skip
    xa, ea = np.concatenate(train_x), np.concatenate(train_y)
    xb, eb = np.concatenate(test_x), np.concatenate(test_y)
    ya, yb = (ea <= 0.5).astype(float), (eb <= 0.5).astype(float)
    preset_b = np.concatenate(test_preset)
    # Sigma's weight held at 0: fitted on the other columns.
    free = np.array([name != "per_sigma_px" for name in WEIGHT_FIELDS])
    w = np.zeros(len(WEIGHT_FIELDS))
    w[free] = fit_logistic(xa[:, free], ya)
    models = {
        "fitted": w,
        "current": weights(ConfidenceConfig()),
        # The model the confidence was before it had gap over blur: the precision's now.
        "previous": weights(PrecisionConfig()),
    }

    def prob(x: np.ndarray, weights_: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-np.clip(x @ weights_, -50, 50)))

    def log_loss(p: np.ndarray, y: np.ndarray) -> float:
        p = np.clip(p, 1e-9, 1 - 1e-9)
        return float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p)))

    # The corners' standard error: detect.precision's (the previous confidence read as the
    # error it implies), against a model fitted to the errors themselves (log sigma linear
    # in the same evidence, sigma's weight 0; tried as the weights, it read the flights
    # worse: detect.precision says by how much).
    w_sigma = np.zeros(len(WEIGHT_FIELDS))
    w_sigma[free] = fit_rayleigh(xa[:, free], ea)
    sigmas = {
        "precision": sigma_from_score(linear_score(xb, PrecisionConfig())),
        "fitted_to_errors": np.exp(xb @ w_sigma),
    }

    return {
        "fitted": dict(zip(WEIGHT_FIELDS, np.round(w, 3).tolist(), strict=True)),
        "corners": {"fit": len(ya), "held_out": len(yb)},
        "beyond_0.5px_share": {"fit": float(1 - ya.mean()), "held_out": float(1 - yb.mean())},
        "held_out_log_loss": {k: round(log_loss(prob(xb, m), yb), 4) for k, m in models.items()},
        "held_out_calibration": {k: calibration(prob(xb, m), yb) for k, m in models.items()},
        # Per preset: one threshold should mean the same under every set of conditions.
        "held_out_calibration_by_preset": {
            k: {p: calibration(prob(xb[preset_b == p], m), yb[preset_b == p]) for p in VIEWS}
            for k, m in models.items()
        },
        "fit_calibration_fitted": calibration(prob(xa, w), ya),
        # Held out, per preset: |error| / sigma, median 1.18 and p90 2.15 if calibrated.
        "held_out_sigma_check": {
            k: {p: sigma_check(eb[preset_b == p], s[preset_b == p]) for p in VIEWS}
            for k, s in sigmas.items()
        },
        "sigma_fitted_to_errors": dict(
            zip(WEIGHT_FIELDS, np.round(w_sigma, 3).tolist(), strict=True)
        ),
    }


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    print(json.dumps(run(), indent=1))
