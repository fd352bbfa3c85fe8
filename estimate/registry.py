"""Estimators by the name ``gazerig replay --estimator`` takes, as ``module:Class`` (imported on use)."""

from __future__ import annotations

import importlib
import inspect

from acquire.errors import ConfigError
from acquire.replay import Estimator

ESTIMATORS: dict[str, str] = {
    "pose_to_tf": "estimate.transforms:PoseToTf",
    "clock_refit": "estimate.clock_refit:ClockRefit",
    "room_map": "estimate.room_map:RoomMapEstimator",
    "sync_align": "estimate.sync_align:SyncAlign",
    "vio": "estimate.vio.estimator:VioEstimator",
    "gaze3d": "estimate.gaze3d.estimator:Gaze3dEstimator",
    "hmgt": "estimate.hmgt_gaze:HmgtEstimator",
    "pupil": "estimate.pupil_replay:PupilEstimator",
    "hmgt_targets": "estimate.hmgt_targets:HmgtTargetsEstimator",
    "screen_gaze": "estimate.screen_gaze:ScreenGazeEstimator",
    "webcam_gaze": "estimate.webcam_gaze:WebcamGazeEstimator",
    "screen_view": "estimate.screen_view:ScreenViewEstimator",
    "hri_gaze": "estimate.hri.estimator:HriGazeEstimator",
    "hri_features": "estimate.hri.estimator:HriFeaturesEstimator",
}


def load_estimator(name: str, **options) -> Estimator:
    path = ESTIMATORS.get(name)
    if path is None:
        raise ConfigError(f"unknown estimator {name!r}; estimators: {', '.join(sorted(ESTIMATORS))}")
    module_name, _, class_name = path.partition(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    try:
        return cls(**options)
    except TypeError as exc:  # an option the estimator does not take
        accepted = [p for p in inspect.signature(cls).parameters if p != "self"]
        raise ConfigError(f"estimator {name!r}: {exc}; its options: {', '.join(accepted) or 'none'}") from None
