import numpy as np
import pytest

from dpmpb import pbspace


def blobs(spread, seed=0):
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    pb = np.concatenate([c + spread * rng.normal(size=(5, 2)) for c in centres])
    return pb, [c for c in "abc" for _ in range(5)]


def test_tight_clusters_score_high_and_mixed_ones_low():
    pb, labels = blobs(0.05)
    good = pbspace.consistency(pb, labels)
    assert good.loo_accuracy == 1.0 and good.silhouette > 0.8 and not good.low
    shuffled = list(np.random.default_rng(1).permutation(labels))
    bad = pbspace.consistency(pb, shuffled)
    assert bad.loo_accuracy < 0.6 and bad.silhouette < 0.1 and bad.low


def test_silhouette_matches_the_textbook_value_on_a_tiny_case():
    pb = np.array([[0.0], [1.0], [4.0], [5.0]])
    # point 0: a = 1, b = mean(4, 5) = 4.5 -> 1 - 1/4.5; symmetric for the others
    expected = np.mean([1 - 1 / 4.5, 1 - 1 / 3.5, 1 - 1 / 3.5, 1 - 1 / 4.5])
    assert pbspace.silhouette(pb, ["a", "a", "b", "b"]) == pytest.approx(expected)


def test_loo_skips_singleton_classes_and_recognition_is_nearest_centroid():
    pb = np.array([[0.0, 0], [0.1, 0], [1.0, 1], [5.0, 5]])
    assert pbspace.loo_accuracy(pb, ["a", "a", "b", "c"]) == 1.0
    assert pbspace.loo_accuracy(pb, ["a", "b", "c", "d"]) is None
    classes, cents = pbspace.centroids(pb, ["a", "a", "b", "c"])
    assert pbspace.nearest(np.array([0.9, 0.8]), classes, cents)[0] == "b"


def test_between_projects_on_the_segment():
    a, b = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    assert pbspace.between(np.array([1.0, 3.0]), a, b) == pytest.approx(0.5)
    assert pbspace.between(np.array([-2.0, 0.0]), a, b) == pytest.approx(-1.0)


def test_pca_keeps_low_dimensional_pb_as_is():
    origin, axes = pbspace.pca(np.ones((4, 2)))
    np.testing.assert_array_equal(origin, 0)
    np.testing.assert_array_equal(axes, np.eye(2))
    pts = np.random.default_rng(0).normal(size=(20, 5)) * [5, 1, 0.1, 0.1, 0.1]
    _, axes = pbspace.pca(pts)
    assert abs(axes[0, 0]) > 0.95
