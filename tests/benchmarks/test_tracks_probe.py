"""benchmarks.probes.tracks: every pair of masks that share a track, and none across tracks."""

import numpy as np

from benchmarks.probes.tracks import track_edges


def test_every_pair_within_a_track_and_none_across():
    np.testing.assert_array_equal(track_edges(np.array([0, 0, 1, 0, 2])), [[0, 1], [0, 3], [1, 3]])
    np.testing.assert_array_equal(track_edges(np.array([1, 0, 1, 0])), [[1, 3], [0, 2]])  # ordered by track
    edges = track_edges(np.array([0, 1, 2]))  # tracks of one mask: no pairs
    assert edges.shape == (0, 2) and edges.dtype == np.int64
