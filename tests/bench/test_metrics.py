import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bclfilter.bench.metrics import (
    MAP_BIN_EDGES_DEG,
    classification_prf,
    cumulative_pose_accuracy,
    mean_prf,
    pose_auc,
    pose_map,
    summarize,
)

# --------------------------------------------------------------------------- classification_prf


def test_prf_hand_computed():
    pred = np.array([1, 1, 1, 0, 0, 0], dtype=bool)
    gt = np.array([1, 0, 0, 1, 0, 0], dtype=bool)
    # tp = 1, |pred| = 3, |gt| = 2 -> P = 1/3, R = 1/2, F = 2 * (1/6) / (5/6) = 2/5
    p, r, f = classification_prf(pred, gt)
    assert p == pytest.approx(1 / 3)
    assert r == pytest.approx(1 / 2)
    assert f == pytest.approx(0.4)
    assert all(isinstance(v, float) for v in (p, r, f))


def test_prf_accepts_0_1_ints():
    assert classification_prf([1, 0, 1], [1, 1, 1]) == pytest.approx((1.0, 2 / 3, 0.8))


def test_prf_nothing_predicted_but_inliers_exist():
    assert classification_prf([False, False, False], [True, False, True]) == (0.0, 0.0, 0.0)


def test_prf_nothing_predicted_and_no_inliers():
    assert classification_prf([False, False], [False, False]) == (1.0, 1.0, 1.0)


def test_prf_empty_pair():
    empty = np.zeros(0, dtype=bool)
    assert classification_prf(empty, empty) == (1.0, 1.0, 1.0)


def test_prf_predictions_but_no_inliers():
    # P = 0 / 2 computed normally, R = 1 by convention, F = 2*0*1/(0+1) = 0
    assert classification_prf([True, True, False], [False, False, False]) == (0.0, 1.0, 0.0)


def test_prf_no_true_positive_gives_f_zero():
    # P = 0/1, R = 0/1 -> P + R = 0 -> F = 0 (not NaN)
    assert classification_prf([True, False], [False, True]) == (0.0, 0.0, 0.0)


def test_prf_perfect():
    assert classification_prf([True, False, True], [True, False, True]) == (1.0, 1.0, 1.0)


def test_prf_length_mismatch_raises():
    with pytest.raises(ValueError, match=r"\(3,\).*\(2,\)"):
        classification_prf([True, False, True], [True, False])


def test_prf_not_1d_raises():
    with pytest.raises(ValueError, match=r"expected .*\(M,\).*\(2, 2\)"):
        classification_prf(np.ones((2, 2), bool), np.ones((2, 2), bool))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.booleans()), max_size=30))
def test_prf_in_unit_interval_and_never_nan(pairs):
    pred = np.array([a for a, _ in pairs], dtype=bool)
    gt = np.array([b for _, b in pairs], dtype=bool)
    for v in classification_prf(pred, gt):
        assert 0.0 <= v <= 1.0 and not math.isnan(v)


# --------------------------------------------------------------------------- mean_prf


def test_mean_prf_averages_per_pair():
    out = mean_prf([(1.0, 0.5, 2 / 3), (0.0, 0.0, 0.0)])
    assert out == pytest.approx({"precision": 0.5, "recall": 0.25, "f1": 1 / 3})


def test_mean_prf_accepts_generator_of_classification_results():
    out = mean_prf(classification_prf(p, g) for p, g in [([1, 0], [1, 0]), ([0, 0], [1, 1])])
    assert out == pytest.approx({"precision": 0.5, "recall": 0.5, "f1": 0.5})


def test_mean_prf_rejects_empty_and_bad_shape():
    with pytest.raises(ValueError, match="at least one"):
        mean_prf([])
    with pytest.raises(ValueError, match=r"\(M, 3\).*\(2, 2\)"):
        mean_prf([(1.0, 1.0), (0.0, 0.0)])


# --------------------------------------------------------------------------- pose_map


def test_map_bin_edges_are_the_protocol_ones():
    np.testing.assert_array_equal(MAP_BIN_EDGES_DEG, [0, 5, 10, 15, 20, 25, 30])


def test_pose_map_hand_computed():
    # e = [1, 7, 12, 40]; bins [0,5) [5,10) [10,15) [15,20) [20,25) [25,30]:
    # hist = [1, 1, 1, 0, 0, 0] / 4 (40 is dropped by np.histogram but counts in the 4)
    # acc  = [0.25, 0.5, 0.75, 0.75, 0.75, 0.75]
    # mAP5 = 0.25; mAP10 = (0.25 + 0.5) / 2 = 0.375;
    # mAP20 = (0.25 + 0.5 + 0.75 + 0.75) / 4 = 2.25 / 4 = 0.5625
    out = pose_map([1.0, 7.0, 12.0, 40.0], [0.0, 0.0, 0.0, 0.0])
    assert out == pytest.approx({"mAP5": 0.25, "mAP10": 0.375, "mAP20": 0.5625})
    assert all(isinstance(v, float) for v in out.values())


def test_pose_map_uses_max_of_rotation_and_translation_error():
    # e = max(3, 6) = 6 -> bin [5, 10): mAP5 = 0, mAP10 = (0 + 1) / 2, mAP20 = (0+1+1+1)/4
    assert pose_map([3.0], [6.0]) == pytest.approx({"mAP5": 0.0, "mAP10": 0.5, "mAP20": 0.75})
    assert pose_map([6.0], [3.0]) == pytest.approx({"mAP5": 0.0, "mAP10": 0.5, "mAP20": 0.75})


def test_pose_map_value_exactly_at_5_goes_to_upper_bin():
    # np.histogram: bins are half-open [a, b) except the last; 5 falls in [5, 10)
    assert pose_map([5.0], [0.0]) == pytest.approx({"mAP5": 0.0, "mAP10": 0.5, "mAP20": 0.75})
    # just below 5 is inside the first bin
    assert pose_map([4.999], [0.0])["mAP5"] == 1.0


def test_cumulative_accuracy_30_is_included_and_above_is_dropped():
    # the last bin [25, 30] is closed: 30 counts, 30.001 is dropped (a failure)
    acc = cumulative_pose_accuracy([30.0, 30.001, 0.0, 25.0], [0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(acc, [0.25, 0.25, 0.25, 0.25, 0.25, 0.75])
    np.testing.assert_allclose(
        acc, np.cumsum(np.histogram([30.0, 30.001, 0.0, 25.0], np.arange(7) * 5)[0] / 4)
    )


def test_pose_map_nan_counts_as_failure():
    # pair 0 failed (NaN, NaN) -> (180, 90); pair 1 e = 1 -> acc = [0.5] * 6
    assert pose_map([np.nan, 1.0], [np.nan, 1.0]) == pytest.approx(
        {"mAP5": 0.5, "mAP10": 0.5, "mAP20": 0.5}
    )
    # a NaN in only one of the two errors also fails the pair
    assert pose_map([1.0, 1.0], [np.nan, 2.0])["mAP5"] == 0.5
    assert pose_map([np.nan, 1.0], [1.0, 2.0])["mAP5"] == 0.5


def test_pose_map_all_perfect_and_all_failed():
    assert pose_map([0.0, 0.0], [0.0, 0.0]) == {"mAP5": 1.0, "mAP10": 1.0, "mAP20": 1.0}
    assert pose_map([180.0, np.nan], [90.0, np.nan]) == {"mAP5": 0.0, "mAP10": 0.0, "mAP20": 0.0}


def test_pose_map_length_mismatch_raises():
    with pytest.raises(ValueError, match=r"same length.*\(3,\).*\(2,\)"):
        pose_map([1.0, 2.0, 3.0], [1.0, 2.0])


def test_pose_map_rejects_empty_negative_and_2d():
    with pytest.raises(ValueError, match="at least one pair"):
        pose_map([], [])
    with pytest.raises(ValueError, match=">= 0"):
        pose_map([-1.0], [0.0])
    with pytest.raises(ValueError, match=r"\(M,\).*\(1, 2\)"):
        pose_map([[1.0, 2.0]], [[1.0, 2.0]])


def test_pose_map_does_not_modify_inputs():
    err_R = np.array([np.nan, 1.0])
    err_t = np.array([np.nan, 1.0])
    pose_map(err_R, err_t)
    assert np.isnan(err_R[0]) and np.isnan(err_t[0])


# --------------------------------------------------------------------------- pose_auc


def test_pose_auc_hand_computed_errors_0_and_10():
    # sorted e = [0, 10], recall = [0.5, 1]; with (0, 0) prepended:
    #   e = [0, 0, 10], r = [0, 0.5, 1]
    # t = 10: points with e < 10 are (0,0), (0,0.5); close at (10, 0.5):
    #   area = 0 (vertical step at 0) + 0.5 * 10 = 5 -> AUC10 = 5 / 10 = 0.5
    #   (the error exactly at 10 does not count)
    # t = 20: all points, close at (20, 1):
    #   area = 0 + (0.5 + 1) / 2 * 10 + 1 * 10 = 17.5 -> AUC20 = 17.5 / 20 = 0.875
    # t = 5: close at (5, 0.5): area = 0.5 * 5 = 2.5 -> AUC5 = 0.5
    out = pose_auc([10.0, 0.0])
    assert out == pytest.approx({"AUC5": 0.5, "AUC10": 0.5, "AUC20": 0.875})
    assert all(isinstance(v, float) for v in out.values())


def test_pose_auc_hand_computed_ramp():
    # e = [0, 2, 4], r = [0, 0.5, 1]; t = 5, close at (5, 1):
    #   area = (0 + 0.5)/2 * 2 + (0.5 + 1)/2 * 2 + 1 * 1 = 0.5 + 1.5 + 1 = 3 -> 3 / 5 = 0.6
    assert pose_auc([4.0, 2.0], thresholds=(5,)) == pytest.approx({"AUC5": 0.6})


def test_pose_auc_nan_is_failure():
    # e = [0, 2, inf], r = [0, 0.5, 1]; t = 5, close at (5, 0.5):
    #   area = 0.5 * 2 * 0.5 + 0.5 * 3 = 0.5 + 1.5 = 2 -> 2 / 5 = 0.4
    assert pose_auc([np.nan, 2.0], thresholds=(5,)) == pytest.approx({"AUC5": 0.4})


def test_pose_auc_extremes_and_key_names():
    assert pose_auc([0.0, 0.0, 0.0]) == {"AUC5": 1.0, "AUC10": 1.0, "AUC20": 1.0}
    assert pose_auc([50.0, np.inf, np.nan]) == {"AUC5": 0.0, "AUC10": 0.0, "AUC20": 0.0}
    assert set(pose_auc([1.0], thresholds=(7.5, 30))) == {"AUC7.5", "AUC30"}


def test_pose_auc_is_not_the_protocol_map():
    # same errors, different numbers: mAP5 = 0.25 (one of four below 5) but AUC5 = 0.225
    e = [1.0, 7.0, 12.0, 40.0]
    assert pose_map(e, [0.0] * 4)["mAP5"] == pytest.approx(0.25)
    # points below 5: e = [0, 1], r = [0, 0.25]; close at (5, 0.25):
    #   area = 0.25 / 2 * 1 + 0.25 * 4 = 0.125 + 1 = 1.125 -> 1.125 / 5 = 0.225
    assert pose_auc(e, thresholds=(5,))["AUC5"] == pytest.approx(0.225)


def test_pose_auc_rejects_bad_input():
    with pytest.raises(ValueError, match="at least one pair"):
        pose_auc([])
    with pytest.raises(ValueError, match=">= 0"):
        pose_auc([-0.5, 1.0])
    with pytest.raises(ValueError, match="> 0"):
        pose_auc([1.0], thresholds=(0,))
    with pytest.raises(ValueError, match=r"\(M,\).*\(2, 1\)"):
        pose_auc([[1.0], [2.0]])


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(min_value=0, max_value=60, allow_nan=False), min_size=1, max_size=20),
    st.floats(min_value=0, max_value=60, allow_nan=False),
)
def test_pose_auc_bounded_permutation_invariant_and_failure_never_helps(errors, extra):
    out = pose_auc(errors)
    assert all(0.0 <= v <= 1.0 + 1e-12 for v in out.values())
    assert pose_auc(errors[::-1]) == pytest.approx(out)
    with_fail = pose_auc(errors + [np.nan])
    with_extra = pose_auc(errors + [extra])
    for k in out:
        assert with_fail[k] <= out[k] + 1e-12
        assert with_fail[k] <= with_extra[k] + 1e-12


# --------------------------------------------------------------------------- summarize


def test_summarize_combines_everything():
    records = [
        {"err_R": 1.0, "err_t": 0.5, "precision": 1.0, "recall": 0.5, "f1": 2 / 3},
        {"err_R": 7.0, "err_t": 2.0, "precision": 0.0, "recall": 0.0, "f1": 0.0},
        {"err_R": 12.0, "err_t": 3.0, "precision": 0.5, "recall": 0.5, "f1": 0.5},
        {"err_R": np.nan, "err_t": np.nan, "precision": 0.5, "recall": 1.0, "f1": 2 / 3},
    ]
    out = summarize(records)
    # e = [1, 7, 12, 180]: same mAP as the hand-computed [1, 7, 12, 40] case
    assert out["num_pairs"] == 4
    assert out["mAP5"] == pytest.approx(0.25)
    assert out["mAP10"] == pytest.approx(0.375)
    assert out["mAP20"] == pytest.approx(0.5625)
    assert out["AUC5"] == pytest.approx(pose_auc([1.0, 7.0, 12.0, np.nan])["AUC5"])
    assert out["AUC20"] == pytest.approx(pose_auc([1.0, 7.0, 12.0, 180.0])["AUC20"])
    # medians with the failure scored as 180 / 90: err_R [1, 7, 12, 180] -> 9.5;
    # err_t [0.5, 2, 3, 90] -> 2.5
    assert out["median_err_R"] == pytest.approx(9.5)
    assert out["median_err_t"] == pytest.approx(2.5)
    assert out["precision"] == pytest.approx(0.5)
    assert out["recall"] == pytest.approx(0.5)
    assert out["f1"] == pytest.approx((2 / 3 + 0 + 0.5 + 2 / 3) / 4)


def test_summarize_from_inlier_masks_and_without_classification():
    recs = [
        {"err_R": 1.0, "err_t": 1.0, "pred_inlier": [1, 1, 0], "gt_inlier": [1, 0, 0]},
        {"err_R": 2.0, "err_t": 1.0, "pred_inlier": [0, 0], "gt_inlier": [0, 0]},
    ]
    out = summarize(recs)
    assert out["precision"] == pytest.approx((0.5 + 1.0) / 2)
    assert out["recall"] == pytest.approx(1.0)
    pose_only = summarize([{"err_R": 1.0, "err_t": 1.0}])
    assert "precision" not in pose_only and pose_only["mAP5"] == 1.0


def test_summarize_rejects_bad_records():
    with pytest.raises(ValueError, match="at least one"):
        summarize([])
    with pytest.raises(ValueError, match=r"records\[1\].*err_t"):
        summarize([{"err_R": 1.0, "err_t": 1.0}, {"err_R": 1.0}])
    with pytest.raises(ValueError, match="1 of 2 records"):
        summarize(
            [
                {"err_R": 1.0, "err_t": 1.0, "precision": 1.0, "recall": 1.0, "f1": 1.0},
                {"err_R": 1.0, "err_t": 1.0},
            ]
        )
