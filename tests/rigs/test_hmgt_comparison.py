"""seed-3's comparison on the simulated lab, in a short configuration (benchmarks/hmgt_comparison.py runs it whole)."""

import numpy as np
import pytest

from drivers.sim.hmgt_protocol import ProtocolSettings, draw_wearings
from rigs.hmgt_comparison import BASELINES, METHODS, pooled, run, summary


@pytest.fixture(scope="module")
def result():
    return run(ProtocolSettings(subjects=1, wearings=2, seed=3))


def test_the_protocol_draws_each_subjects_wearings_with_their_slips():
    settings = ProtocolSettings(subjects=2, wearings=2, depths_m=(0.4,), calibration_deg=np.array([[0.0, 0.0]]),
                                test_deg=np.array([[10.0, 5.0]]), recalibration_deg=np.array([[0.0, 0.0]]), seed=1)
    wearings = draw_wearings(settings)
    assert [(w.subject, w.wearing) for w in wearings] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert wearings[0].eye_model == wearings[1].eye_model != wearings[2].eye_model
    assert not np.allclose(wearings[0].T_slip, wearings[1].T_slip)
    # the slip moves the eyes in the headset's frame by millimetres; the design's nominal centres stay
    moved = np.linalg.norm(wearings[0].centres_m["left"] - wearings[1].centres_m["left"])
    assert 0.0005 < moved < 0.01
    np.testing.assert_allclose(wearings[0].nominal_centres_m["left"], wearings[1].nominal_centres_m["left"])
    fixations = wearings[0].test[0.4]
    assert fixations.frames_px["left"].shape == (1, settings.frames, 2)
    lost = np.isnan(fixations.frames_px["left"][0, :, 0]).mean()
    assert 0.0 < lost < 0.3  # blinks and misses at lost_share = 0.1
    assert np.linalg.norm(fixations.targets_m - fixations.true_targets_m) < 0.0002


def test_every_method_is_scored_at_every_depth(result):
    figures = summary(result)
    for depth in result.settings.depths_m:
        proposed = pooled(result.scores["proposed"], depth)
        # 60 test values (30 points x 2 wearings); the fixation scatter (0.2 deg a point) is their floor, which
        # the joint fit shares
        assert len(proposed) >= 55 and 0.15 < proposed.mean() < 0.5
        assert pooled(result.scores["two_surfaces"], depth).mean() > 3 * proposed.mean()
        assert figures["ratio_to_best_baseline"][str(depth)] < 1.2
        # with the eyeball centre measured one plane (0.4 m) does nearly as well at every depth, half the points
        assert pooled(result.scores["proposed_one_plane"], depth).mean() < 1.15 * proposed.mean()
    assert set(figures["methods"]) == set(METHODS)


def test_without_the_subjects_scatter_the_hybrid_model_is_several_times_better_than_either_baseline():
    clean = run(ProtocolSettings(subjects=1, wearings=1, fixation_sd_deg=0.0, pupil_noise_px=0.0,
                                 eyeball_centre_sd_m=0.0, seed=3))
    for depth in clean.settings.depths_m:
        proposed = pooled(clean.scores["proposed"], depth).mean()
        # the 10-term polynomial of the 3D pupil ray fits the refracting eye to ~0.02 deg; the joint fit's 2D
        # quadratic of the image position leaves ~0.13 deg, the two surfaces ~1.8
        assert proposed < 0.05
        assert proposed < 0.4 * min(pooled(clean.scores[m], depth).mean() for m in BASELINES)


def test_the_single_target_recalibration_undoes_the_slip(result):
    recalibration = summary(result)["recalibration"]
    for row in recalibration.values():
        assert row["not_recalibrated_deg"] > 3.0  # the slip, not recalibrated
        assert row["recalibrated_deg"] < 1.6 * row["primary_deg"]


def test_the_trackers_own_error_is_measured_against_where_the_eyes_looked(result):
    fixations, centre = result.wearings[0].test[0.4], result.wearings[0].centres_m["left"]
    to_target, looked = fixations.true_targets_m - centre, fixations.fixated_m["left"] - centre
    np.testing.assert_allclose(looked[:, 2] + centre[2], fixations.true_targets_m[:, 2])  # on the target's plane
    off_deg = np.degrees(np.arccos(np.sum(to_target * looked, axis=1)
                                   / np.linalg.norm(to_target, axis=1) / np.linalg.norm(looked, axis=1)))
    assert 0.15 < np.sqrt(np.mean(off_deg ** 2)) < 0.45  # 0.2 deg per axis of the subject's scatter: ~0.28 RMS
    figures = summary(result)
    for depth in result.settings.depths_m:
        # without the scatter every method's error falls, the proposed model's most (it is the bigger share of it)
        for method in ("proposed", "joint"):
            assert pooled(result.scores[method], depth, "per_eye_to_gaze_deg").mean() < \
                0.7 * pooled(result.scores[method], depth).mean()
        assert figures["ratio_to_best_baseline_to_gaze"][str(depth)] < figures["ratio_to_best_baseline"][str(depth)]
        assert figures["recalibration_to_gaze"][str(depth)]["not_recalibrated_deg"] > 3.0
