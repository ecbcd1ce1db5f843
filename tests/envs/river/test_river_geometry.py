"""River geometry: the spline table, the Unity loader and the polygon test."""

import jax
import numpy as np
import pytest

import synjax
from synjax.envs.river import geometry


@pytest.fixture(scope="module", params=["default", "heldout"])
def river(request):
    return geometry.load_river(request.param)


def test_loop_closes(river):
    np.testing.assert_array_equal(river.points[-1], river.points[0])
    np.testing.assert_array_equal(river.widths[-1], river.widths[0])


def test_tangents_unit_and_normals_horizontal(river):
    np.testing.assert_allclose(np.linalg.norm(river.tangents, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(river.normals, axis=1), 1.0, atol=1e-9)
    assert np.all(river.normals[:, 1] == 0)
    t = river.tangents[:, [0, 2]]
    assert np.abs(np.sum(t * river.normals[:, [0, 2]], axis=1)).max() < 1e-9


def test_banks_at_half_width(river):
    for bank in (river.up, river.down):
        d = np.linalg.norm(bank - river.points, axis=1)
        np.testing.assert_allclose(d, river.widths / 2, rtol=1e-9)
        np.testing.assert_array_equal(bank[:, 1], river.points[:, 1])
    assert river.polygon.shape == (2 * len(river.points), 2)
    np.testing.assert_array_equal(river.polygon[0], river.up[0, [0, 2]])
    np.testing.assert_array_equal(river.polygon[-1], river.down[0, [0, 2]])
    assert river.y_water == max(river.up[:, 1].max(), river.down[:, 1].max())


def test_nearly_equal_arc_length(river):
    seg = np.diff(river.arclength)
    assert seg.max() / seg.min() < 1.02
    assert abs(seg.mean() - 2.0) < 0.1
    finer = geometry.load_river(river.name, segment_length=1.0)
    assert abs(finer.n_segments - 2 * river.n_segments) <= 2
    np.testing.assert_allclose(finer.length, river.length, rtol=1e-3)


def test_design_features(river):
    assert 250 < river.length < 600
    assert river.widths.max() / river.widths.min() > 2.0
    assert len(river.tributaries) >= 1 and len(river.bridges) >= 1
    # A tributary leaves the main stream: its mouth is in the valid polygon, its far end is not.
    for trib in river.tributaries:
        ends = geometry.points_in_polygon(trib[[0, -1]][:, [0, 2]], river.polygon)
        assert ends[0] and not ends[1]
    # Sharp and slow turns: the heading change over 10 m ranges widely.
    yaw = np.unwrap(np.arctan2(river.tangents[:, 0], river.tangents[:, 2]))
    turn = np.degrees(np.abs(yaw[5:] - yaw[:-5]))
    assert turn.max() > 40 and np.percentile(turn, 10) < 8


def test_two_rivers_differ():
    a, b = geometry.load_river("default"), geometry.load_river("heldout")
    assert a.n_segments != b.n_segments or not np.allclose(a.points, b.points)


def test_reference_file_loads(reference_path):
    river = geometry.load_river(reference_path)
    assert river.n_segments == 152
    assert np.linalg.norm(river.points[-1] - river.points[0]) < 0.05
    np.testing.assert_allclose(river.length, 372.5, atol=0.5)
    np.testing.assert_allclose(np.linalg.norm(river.tangents, axis=1), 1.0, atol=1e-6)
    # The export's own bank points are used as they are: symmetric about the centre, and at
    # width / 2 to within 20% (Unity's mesh, not exactly the widths).
    d_up = np.linalg.norm(river.up - river.points, axis=1)
    d_down = np.linalg.norm(river.down - river.points, axis=1)
    np.testing.assert_allclose(d_up, d_down, rtol=1e-4)
    np.testing.assert_allclose(d_up, river.widths / 2, rtol=0.2)
    assert [b.index for b in river.bridges] == [47]
    np.testing.assert_allclose(river.y_water, 10.3995, atol=1e-3)
    env, _ = synjax.make("River-file-v0", river_path=str(reference_path), obs_mode="state")
    assert env.n_segments == 152


def test_polygon_hand_made():
    # A square ring: outer 0..10, inner 3..7, traced as one polygon like the river's.
    outer = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]], float)
    inner = np.array([[3, 3], [3, 7], [7, 7], [7, 3], [3, 3]], float)
    poly = np.concatenate([outer, inner])
    pts = np.array([[1, 1], [5, 1], [9, 9], [5, 5], [4, 6], [-1, 5], [11, 5], [5, 12]], float)
    expect = [True, True, True, False, False, False, False, False]
    assert geometry.points_in_polygon(pts, poly).tolist() == expect
    # On an edge the rule is half-open: the left edge of a square is in, the right edge out.
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert geometry.points_in_polygon(np.array([[0.0, 0.5], [1.0, 0.5]]), square).tolist() == [
        True,
        False,
    ]


def test_polygon_on_the_river(river):
    env, _ = synjax.make("River-v0", river=river.name, obs_mode="state")
    i = np.arange(3, river.n_segments, 7)  # (points on the seam line itself are on an edge)
    p, n, w = river.points[i][:, [0, 2]], river.normals[i][:, [0, 2]], river.widths[i][:, None]
    inside = np.concatenate([p, p + n * (w / 2 - 0.01), p - n * (w / 2 - 0.01)])
    outside = np.concatenate([p + n * (w / 2 + 0.01), p - n * (w / 2 + 0.01), p + n * w * 3])
    assert geometry.points_in_polygon(inside, river.polygon).all()
    assert not geometry.points_in_polygon(outside, river.polygon).any()
    # The env's jnp test agrees with NumPy's on the same points and on random ones.
    rng = np.random.default_rng(0)
    lo, hi = river.polygon.min(0), river.polygon.max(0)
    pts = np.concatenate([inside, outside, rng.uniform(lo, hi, (2000, 2))]).astype(np.float32)
    got = np.asarray(jax.jit(env.inside_polygon)(pts))
    np.testing.assert_array_equal(got, geometry.points_in_polygon(pts, river.polygon))
    assert 0.1 < got[-2000:].mean() < 0.5


def test_bad_inputs():
    with pytest.raises(ValueError):
        geometry.river_from_control_points([[0, 0, 0, 1]] * 3)
    with pytest.raises(FileNotFoundError):
        geometry.load_river("no_such_river")
    with pytest.raises(ValueError):
        synjax.make("River-v0", no_such_param=1)
    with pytest.raises(ValueError):
        synjax.make("River-file-v0")
