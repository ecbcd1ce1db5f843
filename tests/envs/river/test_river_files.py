"""River files: one validation pass before anything is built, and re-centred coordinates.

Every bad file is a `ValueError` whose message names the file, the field and the value."""

import copy
import json
import math
from pathlib import Path

import jax
import numpy as np
import pytest

import synjax
from synjax.envs.river import env as river_env
from synjax.envs.river import geometry, world
from synjax.envs.river.follower import follower_episodes

DEFAULT = json.loads((geometry.RIVERS_DIR / "default.json").read_text())
BEFORE = Path(__file__).parent / "data" / "shipped_rivers_before.npz"


def _write(tmp_path, data, name="river.json") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def _fails(path, field, value, **kw) -> str:
    """Loads `path` expecting a ValueError naming the file, `field` and `value`."""
    with pytest.raises(ValueError) as e:
        geometry.load_river(path, **kw)
    msg = str(e.value)
    assert str(path) in msg, msg
    assert field in msg, msg
    assert value in msg, msg
    assert isinstance(e.value, geometry.RiverFileError)
    return msg


def _edit(**changes):
    """The default river's data with `changes` applied (keys as paths: "bridges.0.index")."""
    data = copy.deepcopy(DEFAULT)
    for key, value in changes.items():
        *path, last = key.split(".")
        node = data
        for k in path:
            node = node[int(k)] if isinstance(node, list) else node[k]
        if isinstance(node, list):
            node[int(last)] = value
        elif value is _DROP:
            del node[last]
        else:
            node[last] = value
    return data


_DROP = object()


def _scaled(factor: float, shift: float = 0.0):
    """The default river's data with its horizontal coordinates scaled and shifted."""
    data = copy.deepcopy(DEFAULT)
    c = np.asarray(data["control_points"])
    c[:, [0, 2]] = c[:, [0, 2]] * factor + shift
    data["control_points"] = c.tolist()
    for trib in data["tributaries"]:
        t = np.asarray(trib["control_points"])
        t[:, :2] = t[:, :2] * factor + shift
        trib["control_points"] = t.tolist()
    for bridge in data["bridges"]:
        bridge["at"] = [v * factor + shift for v in bridge["at"]]
    return data


def _unity(n_points: int, radius: float = 30.0, width: float = 6.0):
    """A circular river in the Unity export format, `n_points` points (the last closes it)."""
    a = np.linspace(0.0, 2 * np.pi, n_points)
    p = np.stack([radius * np.sin(a), np.zeros(n_points), radius * np.cos(a)], 1)
    t = np.stack([np.cos(a), np.zeros(n_points), -np.sin(a)], 1)
    n = geometry.horizontal_normals(t)
    return {
        "spline_origin_world": [0.0, 2.0, 0.0],
        "points": p.tolist(),
        "pointsUp": (p + width / 2 * n).tolist(),
        "pointsDown": (p - width / 2 * n).tolist(),
        "tangents": t.tolist(),
        "widths": [width] * n_points,
    }


# ---------------------------------------------------------------------------------------------
# The file itself


def test_missing_file(tmp_path):
    path = tmp_path / "no_such_river.json"
    msg = _fails(path, "river_path", "no_such_river.json")
    assert "no such file" in msg
    with pytest.raises(FileNotFoundError):  # also what it was before
        geometry.load_river(path)
    with pytest.raises(ValueError, match="no_such_river"):
        synjax.make("River-file-v0", river_path=str(path), obs_mode="state")


def test_unreadable_file(tmp_path):
    _fails(tmp_path, "river_path", str(tmp_path))  # a directory
    path = tmp_path / "latin1.json"
    path.write_bytes(b'{"name": "caf\xe9"}')
    _fails(path, "(contents)", "byte 13")


def test_invalid_json(tmp_path):
    path = _write(tmp_path, '{"control_points": [[0, 0, 0, 5],\n ]}')
    msg = _fails(path, "(contents)", "line 2, column 2")
    assert "invalid JSON" in msg
    _fails(_write(tmp_path, "[1, 2, 3]", "list.json"), "(top level)", "list")


# ---------------------------------------------------------------------------------------------
# Numbers


@pytest.mark.parametrize(
    "key, value, field, shown",
    [
        ("control_points.2", [math.nan, 0.0, 10.0, 6.0], "control_points[2][0]", "nan"),
        ("control_points.5", [10.0, 0.0, 10.0, math.inf], "control_points[5][3]", "inf"),
        (
            "tributaries.0.control_points.1",
            [52.0, -math.inf, 6.0],
            "tributaries[0].control_points[1][1]",
            "-inf",
        ),
        ("bridges.0.deck_top", math.nan, "bridges[0].deck_top", "nan"),
        ("bridges.0.at", [math.nan, 108.5], "bridges[0].at[0]", "nan"),
        ("segment_length", math.inf, "segment_length", "inf"),
    ],
)
def test_non_finite_numbers(tmp_path, key, value, field, shown):
    path = _write(tmp_path, _edit(**{key: value}))  # json writes NaN / Infinity literals
    assert "NaN" in path.read_text() or "Infinity" in path.read_text()
    assert "finite" in _fails(path, field, shown)


@pytest.mark.parametrize(
    "key, value, field, shown",
    [
        ("points.4", [math.nan, 0.0, 0.0], "points[4][0]", "nan"),
        ("widths.7", math.inf, "widths[7]", "inf"),
        ("spline_origin_world", [0.0, math.nan, 0.0], "spline_origin_world[1]", "nan"),
    ],
)
def test_non_finite_numbers_unity(tmp_path, key, value, field, shown):
    data = _unity(33)
    *path, last = key.split(".")
    node = data[path[0]] if path else data
    node[int(last) if path else last] = value
    _fails(_write(tmp_path, data), field, shown)


def test_not_a_number(tmp_path):
    _fails(
        _write(tmp_path, _edit(**{"control_points.3": [1.0, 0.0, "ten", 5.0]})),
        "control_points[3][2]",
        "'ten'",
    )
    _fails(
        _write(tmp_path, _edit(**{"control_points.3": [1.0, 0.0, 5.0]})),
        "control_points[3]",
        "[1.0, 0.0, 5.0]",
    )
    _fails(_write(tmp_path, _edit(**{"bridges.0.deck_width": "3"})), "bridges[0].deck_width", "'3'")


@pytest.mark.parametrize(
    "key, value, field, shown",
    [
        ("control_points.4", [20.0, 0.0, 30.0, 0.0], "control_points[4][3]", "0.0"),
        ("control_points.4", [20.0, 0.0, 30.0, -3.0], "control_points[4][3]", "-3.0"),
        (
            "tributaries.1.control_points.2",
            [-40.0, 48.0, 0],
            "tributaries[1].control_points[2][2]",
            "0.0",
        ),
        ("segment_length", 0, "segment_length", "0"),
        ("segment_length", -2.0, "segment_length", "-2.0"),
        ("bridges.0.deck_width", 0.0, "bridges[0].deck_width", "0.0"),
        ("bridges.0.overhang", -1.0, "bridges[0].overhang", "-1.0"),
        ("bridges.0.pier_size", 0, "bridges[0].pier_size", "0"),
        ("bridges.0.deck_top", 6.5, "bridges[0].deck_top", "6.5"),  # = the default deck_bottom
        ("bridges.0.deck_bottom", 0.5, "bridges[0].deck_bottom", "0.5"),
    ],
)
def test_non_positive_sizes(tmp_path, key, value, field, shown):
    _fails(_write(tmp_path, _edit(**{key: value})), field, shown)


def test_non_positive_segment_length_argument(tmp_path):
    # An explicit 0 used to fall back to the file's value silently.
    _fails(_write(tmp_path, DEFAULT), "segment_length (argument)", "0", segment_length=0.0)


def test_non_positive_unity_width(tmp_path):
    data = _unity(33)
    data["widths"][5] = 0.0
    _fails(_write(tmp_path, data), "widths[5]", "0.0")


def test_unity_banks_equal(tmp_path):
    """pointsUp == pointsDown (zero width) used to give NaN normals and observations."""
    data = _unity(33)
    data["pointsDown"][6] = list(data["pointsUp"][6])
    _fails(_write(tmp_path, data), "pointsUp[6]", str(data["pointsUp"][6][0])[:6])
    data["pointsDown"] = copy.deepcopy(data["pointsUp"])
    assert "pointsDown[0]" in _fails(_write(tmp_path, data), "pointsUp[0]", "[")


# ---------------------------------------------------------------------------------------------
# Counts and structure


def test_too_few_points(tmp_path):
    # Ours: 4 control points, the fewest a closed uniform Catmull-Rom spline is made of.
    path = _write(tmp_path, _edit(control_points=DEFAULT["control_points"][:3]))
    assert "at least 4" in _fails(path, "len(control_points)", "3")
    # A Unity export: 9 points (8 segments, our sampler's floor).
    assert "at least 9" in _fails(_write(tmp_path, _unity(3)), "len(points)", "3")
    _fails(_write(tmp_path, _unity(8)), "len(points)", "8")
    geometry.load_river(_write(tmp_path, _unity(9)))
    path = _write(tmp_path, _edit(**{"tributaries.0.control_points": [[50.0, -10.0, 8.0]]}))
    _fails(path, "len(tributaries[0].control_points)", "1")
    # Unity arrays that disagree in length.
    data = _unity(33)
    data["tangents"] = data["tangents"][:-1]
    _fails(_write(tmp_path, data), "len(tangents)", "32")


def test_degenerate_loop(tmp_path):
    path = _write(tmp_path, {"control_points": [[5.0, 0.0, 5.0, 4.0]] * 6})
    assert _fails(path, "control_points", "[[5.0, 0.0, 5.0, 4.0]").endswith("has no length")


def test_missing_keys(tmp_path):
    data = _unity(33)
    del data["widths"]
    msg = _fails(_write(tmp_path, data), "control_points", "lacks widths")
    assert "missing" in msg


@pytest.mark.parametrize(
    "bridge, field, shown",
    [
        ({"at": [36.0, 108.5], "deck_widht": 3.0}, "bridges[0].deck_widht", "3.0"),
        ({"index": "abc"}, "bridges[0].index", "'abc'"),
        ({"index": 12.5}, "bridges[0].index", "12.5"),
        ({"index": True}, "bridges[0].index", "True"),
        ({"index": 202}, "bridges[0].index", "202"),  # N = 202: 0..201
        ({"index": -1}, "bridges[0].index", "-1"),
        ({"index": 3, "at": [36.0, 108.5]}, "bridges[0]", "'index': 3"),
        ({"deck_top": 9.0}, "bridges[0]", "'deck_top': 9.0"),
        ({"index": 3, "piers": "yes"}, "bridges[0].piers", "'yes'"),
        ("bridge", "bridges[0]", "'bridge'"),
    ],
)
def test_bad_bridges(tmp_path, bridge, field, shown):
    msg = _fails(_write(tmp_path, _edit(bridges=[bridge])), field, shown)
    if "deck_widht" in field:
        assert "unknown bridge field" in msg and "deck_width" in msg
    if field.endswith(".index") and shown != "True":
        assert "0..201" in msg


def test_bad_bridges_argument(tmp_path):
    path = _write(tmp_path, DEFAULT)
    _fails(path, "bridges (argument)[0].index", "'abc'", bridges=[{"index": "abc"}])
    with pytest.raises(ValueError, match=r"bridges \(argument\)\[0\]\.colour"):
        synjax.make(
            "River-file-v0",
            river_path=str(path),
            obs_mode="state",
            bridges=[{"index": 3, "colour": "red"}],
        )


def test_tributary_without_control_points(tmp_path):
    data = _edit(**{"tributaries.1": {"points": [[-12.0, 48.0, 5.0], [-26.0, 52.0, 4.5]]}})
    msg = _fails(_write(tmp_path, data), "tributaries[1]", "'points'")
    assert "needs 'control_points'" in msg


# ---------------------------------------------------------------------------------------------
# Geometry


def _figure_eight(n=16, width=6.0):
    t = 2 * np.pi * np.arange(n) / n
    return [[80 * np.sin(a), 0.0, 40 * np.sin(2 * a), width] for a in t]


def test_figure_eight_centreline(tmp_path):
    path = _write(tmp_path, {"control_points": _figure_eight()})
    msg = _fails(path, "control_points", "(x, z) = (")
    assert "centreline" in msg and "crosses itself" in msg
    # The crossing is at the origin of the file's coordinates (the river is re-centred).
    x, z = (float(v) for v in msg.split("(x, z) = (")[1].split(")")[0].split(","))
    assert abs(x) < 1.0 and abs(z) < 1.0
    # The same in the Unity format: the export's own centreline.
    r = geometry.river_from_polyline(np.asarray(_figure_eight(64))[:, [0, 2]], 6.0)
    data = geometry.unity_like_export(r)
    _fails(_write(tmp_path, data, "unity8.json"), "points", "crosses itself")


def test_bank_crossing_itself(tmp_path):
    """A square loop with a wide river: the centreline is simple, the inner bank loops at the
    corners."""
    side = [0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
    pts = (
        [(x, 0.0) for x in side]
        + [(100.0, z) for z in side[1:]]
        + [(x, 100.0) for x in side[-2::-1]]
        + [(0.0, z) for z in side[-2:0:-1]]
    )
    ctrl = [[x, 0.0, z, 34.0] for x, z in pts]
    msg = _fails(_write(tmp_path, {"control_points": ctrl}), "control_points", "bank")
    assert "crosses itself" in msg and "centreline" not in msg
    narrow = [[x, 0.0, z, 6.0] for x, z in pts]
    geometry.load_river(_write(tmp_path, {"control_points": narrow}, "narrow.json"))


def test_crossing_test_itself():
    ring = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]], float)
    assert len(geometry.polyline_crossings(ring)) == 0
    bow = np.array([[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]], float)  # a bow tie
    assert geometry.polyline_crossings(bow).tolist() == [[0, 2]]
    touch = np.array([[0, 0], [10, 0], [5, 0], [5, 5], [0, 5], [0, 0]], float)  # folds back
    assert len(geometry.polyline_crossings(touch, closed=True)) > 0
    # Against every pair on a random closed walk.
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(size=(60, 2)), axis=0)
    walk = np.concatenate([walk, walk[:1]])
    a, b = walk[:-1], walk[1:]
    i, j = np.triu_indices(len(a), 2)
    keep = ~((i == 0) & (j == len(a) - 1))
    i, j = i[keep], j[keep]
    brute = geometry._segments_meet(a[i], b[i], a[j], b[j])
    got = geometry.polyline_crossings(walk)
    assert got.tolist() == np.stack([i[brute], j[brute]], 1).tolist() and len(got) > 0


# ---------------------------------------------------------------------------------------------
# Size limits


def test_segment_count_limit(tmp_path, monkeypatch):
    path = _write(tmp_path, DEFAULT)
    msg = _fails(path, "segment_length", "0.0001", segment_length=1e-4)
    assert f"MAX_SEGMENTS = {geometry.MAX_SEGMENTS}" in msg
    msg = _fails(
        _write(tmp_path, _edit(segment_length=1e-4), "fine.json"), "segment_length", "0.0001"
    )
    monkeypatch.setattr(geometry, "MAX_SEGMENTS", 100)  # a Unity export's own points count
    msg = _fails(_write(tmp_path, _unity(102), "long.json"), "len(points)", "102")
    assert "over the limit of 101" in msg


def test_world_raster_limit(tmp_path):
    path = _write(tmp_path, _scaled(12.0))  # 2.7 x 2.4 km: 5400 x 4860 cells at 0.5 m
    river = geometry.load_river(path)
    nz, nx = world.world_shape(river, 0.5)
    assert nz * nx > world.MAX_WORLD_CELLS
    with pytest.raises(ValueError) as e:
        synjax.make("River-file-v0", river_path=str(path))  # rgb: checked before building
    msg = str(e.value)
    assert str(path) in msg and "world_res = 0.5" in msg
    assert f"MAX_WORLD_CELLS = {world.MAX_WORLD_CELLS}" in msg and f"{nx} x {nz}" in msg
    with pytest.raises(ValueError, match="world_res = 0.5"):
        world.build_world(river)
    # A coarser raster fits; the state observation needs none.
    world.check_world_size(river, 1.0)
    synjax.make("River-file-v0", river_path=str(path), obs_mode="state")
    # The reset's 1 m cover grid has the same limit.
    far = _write(tmp_path, _scaled(40.0), "huge.json")
    with pytest.raises(ValueError) as e:
        synjax.make("River-file-v0", river_path=str(far), obs_mode="state")
    assert str(far) in str(e.value) and "extent (x, z)" in str(e.value)
    with pytest.raises(ValueError, match="world_res"):
        synjax.make("River-v0", world_res=math.nan)


# ---------------------------------------------------------------------------------------------
# Re-centring


def test_shifted_river_is_the_same_river(tmp_path):
    """A river 1e7 m from the origin loads into the same local arrays (float32 would round
    its absolute coordinates to 1 m), and the follower flies the same lap on it."""
    near = geometry.load_river(_write(tmp_path, _scaled(1.0), "near.json"))
    far = geometry.load_river(_write(tmp_path, _scaled(1.0, 1e7), "far.json"))
    np.testing.assert_array_equal(far.origin - near.origin, [1e7, 0.0, 1e7])
    for k in ("points", "tangents", "widths", "up", "down", "polygon"):
        np.testing.assert_array_equal(getattr(far, k), getattr(near, k), err_msg=k)
    assert [b.index for b in far.bridges] == [b.index for b in near.bridges]
    for a, b in zip(far.tributaries, near.tributaries, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(geometry.bridge_boxes(far), geometry.bridge_boxes(near))
    assert np.abs(far.points[:, [0, 2]]).max() < 200
    envs = [
        synjax.make("River-file-v0", river_path=str(tmp_path / f), obs_mode="state")
        for f in ("near.json", "far.json")
    ]
    for k in ("_p_xz", "_t_xz", "_n_xz", "_poly", "_bands", "_cells", "_boxes", "_bridge_gap"):
        np.testing.assert_array_equal(getattr(envs[0][0], k), getattr(envs[1][0], k), err_msg=k)
    laps = []
    for env, params in envs:
        out = follower_episodes(env, params, jax.random.split(jax.random.PRNGKey(2), 1), 500)
        laps.append([np.asarray(x).tolist() for x in out])
    assert laps[0] == laps[1]
    assert laps[0][2] == [river_env.EVENT_LAP]


def test_shifted_unity_export(reference_path, tmp_path):
    data = json.loads(reference_path.read_text())
    ref = geometry.load_river(reference_path)
    x, y, z = data["spline_origin_world"]
    data["spline_origin_world"] = [x + 1e7, y, z + 1e7]
    far = geometry.load_river(_write(tmp_path, data, "far.json"))
    np.testing.assert_allclose(far.origin - ref.origin, [1e7, 0.0, 1e7])
    for k in ("points", "up", "down"):
        np.testing.assert_allclose(getattr(far, k), getattr(ref, k), atol=1e-8, err_msg=k)
    # The reference bridge is recognised by its documented world position: not this copy's.
    assert [b.index for b in ref.bridges] == [47] and far.bridges == ()


def test_bridge_at_is_in_file_coordinates(tmp_path):
    data = _scaled(1.0, 5000.0)
    river = geometry.load_river(_write(tmp_path, data))
    i = river.bridges[0].index
    at = np.asarray(data["bridges"][0]["at"])
    assert np.hypot(*(river.points[i, [0, 2]] + river.origin[[0, 2]] - at)) < 3.0
    assert i == geometry.load_river("default").bridges[0].index


# ---------------------------------------------------------------------------------------------
# The shipped rivers and the reference load as before (up to the re-centring offset)


@pytest.mark.parametrize("name", ["default", "heldout"])
def test_shipped_rivers_unchanged(name):
    before = np.load(BEFORE)
    river = geometry.load_river(name)
    assert river.origin[1] == 0 and np.all(river.origin == np.round(river.origin))
    for k in ("points", "up", "down"):
        np.testing.assert_allclose(
            getattr(river, k) + river.origin, before[f"{name}_{k}"], rtol=0, atol=1e-9, err_msg=k
        )
    for k in ("tangents", "widths"):
        np.testing.assert_allclose(getattr(river, k), before[f"{name}_{k}"], rtol=0, atol=1e-12)
    assert [b.index for b in river.bridges] == before[f"{name}_bridges"].tolist()
    tribs = np.concatenate(river.tributaries) + np.concatenate([river.origin, [0.0]])
    np.testing.assert_allclose(tribs, before[f"{name}_tributaries"], rtol=0, atol=1e-9)


def test_reference_file_unchanged(reference_path):
    data = json.loads(reference_path.read_text())
    river = geometry.load_river(reference_path)
    origin = np.asarray(data["spline_origin_world"])
    for key, k in (("points", "points"), ("pointsUp", "up"), ("pointsDown", "down")):
        np.testing.assert_allclose(
            getattr(river, k) + river.origin,
            np.asarray(data[key]) + origin,
            rtol=0,
            atol=1e-12,
            err_msg=k,
        )
    np.testing.assert_array_equal(river.tangents, data["tangents"])
    np.testing.assert_array_equal(river.widths, data["widths"])
    assert [b.index for b in river.bridges] == [47]


# ---------------------------------------------------------------------------------------------
# The faster raster helpers give the answers of the plain ones


def test_segment_clearance_and_polygon_test_are_exact():
    river = geometry.load_river("heldout")
    rng = np.random.default_rng(1)
    x0, x1, z0, z1 = river.bounds(40.0)
    xz = rng.uniform([x0, z0], [x1, z1], (3000, 2))
    p, w = river.points[:, [0, 2]], river.widths
    a, b = p[:-1], p[1:]
    ab = b - a
    t = np.clip(((xz[:, None] - a) * ab).sum(-1) / (ab**2).sum(1), 0, 1)
    brute = (
        np.linalg.norm(xz[:, None] - (a + t[..., None] * ab), axis=-1)
        - (w[:-1] + t * (w[1:] - w[:-1])) / 2
    ).min(1)
    got = geometry.segment_clearance(xz, a, b, w[:-1] / 2, w[1:] / 2, 20.0)
    near = brute < 20.0
    assert near.sum() > 500 and (~near).sum() > 500
    np.testing.assert_array_equal(got[near], brute[near])
    assert (got[~near] >= 20.0).all()
    # Even-odd test against all edges at once.
    poly = river.polygon
    e0, e1 = poly, np.roll(poly, -1, axis=0)
    dz = np.where(e1[:, 1] == e0[:, 1], 1.0, e1[:, 1] - e0[:, 1])
    pz, px = xz[:, 1:2], xz[:, 0:1]
    straddle = (e0[:, 1] > pz) != (e1[:, 1] > pz)
    x_cross = e0[:, 0] + (pz - e0[:, 1]) * (e1[:, 0] - e0[:, 0]) / dz
    inside = (straddle & (px < x_cross)).sum(-1) % 2 == 1
    np.testing.assert_array_equal(geometry.points_in_polygon(xz, poly), inside)


# ---------------------------------------------------------------------------------------------
# Widths, heights and the extent


def test_width_below_the_drone(tmp_path):
    """A width under the drone's 0.5 m box used to be raised to 0.5 m without a word."""
    assert geometry.MIN_WIDTH == 2 * river_env.AGENT_HALF
    path = _write(tmp_path, _edit(**{"control_points.5": [92.0, 0.0, 28.0, 1e-6]}))
    assert "MIN_WIDTH = 0.5" in _fails(path, "control_points[5][3]", "1e-06")
    # Where the spline through the widths overshoots below it between control points.
    data = _edit(
        **{"control_points.4": [88.0, 0.0, 10.0, 30.0], "control_points.5": [92.0, 0.0, 28.0, 0.6]}
    )
    msg = _fails(_write(tmp_path, data, "dip.json"), "control_points[", "dips to")
    assert "MIN_WIDTH" in msg
    data = _unity(33)
    data["widths"][7] = 0.1
    _fails(_write(tmp_path, data, "u1.json"), "widths[7]", "0.1")
    data = _unity(33)  # banks 0.2 m apart
    data["pointsUp"][4] = data["pointsDown"][4][:]
    data["pointsUp"][4][0] += 0.2
    assert "0.2 m from pointsDown[4]" in _fails(
        _write(tmp_path, data, "u2.json"), "pointsUp[4]", "["
    )


def test_heights_do_not_count_in_the_sampling(tmp_path):
    """The loop is sampled by horizontal length: one control point 1000 m up used to multiply
    the segments by 6.5; heights only set y_water."""
    flat = geometry.load_river("default")
    high = geometry.load_river(_write(tmp_path, _edit(**{"control_points.5": [92, 1000, 28, 8]})))
    assert high.n_segments == flat.n_segments and high.y_water > 990.0
    np.testing.assert_array_equal(high.widths, flat.widths)
    np.testing.assert_array_equal(high.points[:, [0, 2]], flat.points[:, [0, 2]])
    np.testing.assert_allclose(high.polygon, flat.polygon, rtol=0, atol=1e-12)
    path = _write(tmp_path, _edit(**{"control_points.5": [92, 2e4, 28, 8]}), "higher.json")
    assert "MAX_HEIGHT_M" in _fails(path, "control_points[5][1]", "20000.0")
    data = _unity(33)
    data["spline_origin_world"] = [0.0, 1e12, 0.0]
    msg = _fails(_write(tmp_path, data, "u.json"), "points[", "1000000000000.0")
    assert "spline_origin_world" in msg


def test_extent_bound_before_building(tmp_path):
    """A tributary point at 1e12 m used to make the env allocate 7.8 TiB for its reset grid."""
    assert geometry.MAX_EXTENT_M == world.MAX_WORLD_CELLS * river_env.CELL_M
    path = _write(tmp_path, _edit(**{"tributaries.0.control_points.3": [1e12, -54.0, 4.0]}))
    msg = _fails(path, "tributaries[0].control_points[3]", "1000000000000.0")
    assert "MAX_EXTENT_M" in msg
    with pytest.raises(geometry.RiverFileError, match="MAX_EXTENT_M"):
        synjax.make("River-file-v0", river_path=str(path), obs_mode="state")
    data = _unity(33)
    data["points"][9][2] = -1e12
    _fails(_write(tmp_path, data, "u.json"), "points[9]", "-1000000000000.0")
    # A river far from the origin but small is fine (re-centred).
    geometry.load_river(_write(tmp_path, _scaled(1.0, 1e12), "far.json"))


# ---------------------------------------------------------------------------------------------
# Keys


@pytest.mark.parametrize(
    "key, where, field, hint",
    [
        ("brigdes", "", "brigdes", "did you mean 'bridges'?"),
        ("segment_lenght", "", "segment_lenght", "did you mean 'segment_length'?"),
        ("points", "", "points", "a key of a Unity export"),
        ("widht", "tributaries.0", "tributaries[0].widht", "known: control_points"),
        ("deck_botom", "bridges.0", "bridges[0].deck_botom", "did you mean 'deck_bottom'?"),
    ],
)
def test_unknown_keys(tmp_path, key, where, field, hint):
    data = _edit()
    node = data
    for k in where.split(".") if where else []:
        node = node[int(k)] if isinstance(node, list) else node[k]
    node[key] = 5.0
    assert hint in _fails(_write(tmp_path, data), field, "5.0")


def test_unknown_unity_keys(tmp_path, reference_path):
    data = _unity(33)
    data["pointsUP"] = data.pop("pointsUp")  # detected as a Unity export by its other keys
    assert "did you mean 'pointsUp'?" in _fails(_write(tmp_path, data), "pointsUP", "[[")
    data = _unity(33)
    data["colour"] = "blue"
    assert "a Unity export's keys" in _fails(_write(tmp_path, data), "colour", "'blue'")
    # The reference export's mesh keys (traingleDensity, width, vertsInShape, note) are known.
    assert set(json.loads(reference_path.read_text())) <= set(geometry.UNITY_FILE_KEYS)


# ---------------------------------------------------------------------------------------------
# Bridges off the main river


def test_bridge_off_the_river(tmp_path):
    """An `at` far away, or on a tributary, used to be moved to the nearest main-river point."""
    msg = _fails(
        _write(tmp_path, _edit(bridges=[{"at": [6900.0, 0.0]}])), "bridges[0].at", "[6900.0, 0.0]"
    )
    assert "is 6807.9 m from the main river's nearest centreline point 56" in msg
    msg = _fails(
        _write(tmp_path, _edit(bridges=[{"at": [57.0, -40.0]}])), "bridges[0].at", "[57.0, -40.0]"
    )
    assert "on tributaries[0]" in msg and "30.6 m away" in msg
    path = _write(tmp_path, DEFAULT, "default_copy.json")
    _fails(path, "bridges (argument)[0].at", "6900.0", bridges=[{"at": [6900.0, 0.0]}])
    # Within the deck's reach of the river, beyond its bank, is still a bridge across it.
    river = geometry.load_river("default")
    i = river.bridges[0].index
    p, n = river.points[i, [0, 2]] + river.origin[[0, 2]], river.normals[i, [0, 2]]
    at = p + n * (river.widths[i] / 2 + 3.0)
    moved = geometry.load_river(path, bridges=[{"at": at.tolist()}])
    assert [b.index for b in moved.bridges] == [i]


# ---------------------------------------------------------------------------------------------
# Banks turned inside out or meeting; bends tighter than the drone's flying turn


def _circle(radius, width, n=8):
    a = 2 * np.pi * np.arange(n) / n
    return [[radius * np.cos(t), 0.0, radius * np.sin(t), width] for t in a]


def test_loop_thinner_than_its_width(tmp_path):
    """A 3 m loop 10 m wide: its inner bank turns inside out without crossing itself."""
    r = geometry.river_from_polyline(np.asarray(_circle(3.0, 10.0, 12))[:, [0, 2]], 10.0)
    assert all(len(geometry.polyline_crossings(b[:, [0, 2]])) == 0 for b in (r.up, r.down))
    assert len(geometry.bank_folds(r.points, r.down)) == r.n_segments
    msg = _fails(
        _write(tmp_path, {"control_points": _circle(3.0, 10.0)}),
        "control_points[",
        "turns back on itself",
    )
    assert "10 m wide" in msg and "radius of 2.98 m" in msg
    msg = _fails(
        _write(tmp_path, _unity(33, radius=3.0, width=10.0), "u.json"),
        "points",
        "turns back on itself",
    )
    assert "radius of 3 m" in msg
    # 5 m wide, the same loop is a river (its 3 m bend is tighter than the drone's flying turn).
    geometry.load_river(_write(tmp_path, {"control_points": _circle(3.0, 5.0)}, "ok.json"))


def test_banks_meeting(tmp_path):
    """A Unity export whose banks swap sides at one point: neither bank crosses itself."""
    data = _unity(33)
    data["pointsUp"][10], data["pointsDown"][10] = data["pointsDown"][10], data["pointsUp"][10]
    msg = _fails(_write(tmp_path, data), "pointsUp, pointsDown", "meet at (x, z)")
    assert "bank pointsUp (segment 9)" in msg and "bank pointsDown (segment 9)" in msg


def test_bends_tighter_than_the_flying_turn_are_accepted(reference_path):
    """Turning 10 degrees and flying 1 m a step, the drone circles with a radius of 5.74 m; it
    turns on the spot (yaw alone) to fly tighter bends, as the scripted follower does on the
    reference river's 2.5 m bend (a lap there: test_river_rules), so such bends load silently
    (pytest turns warnings into errors)."""
    flying = river_env.FORWARD_STEP / (2 * np.sin(np.radians(river_env.YAW_STEP_DEG / 2)))
    assert abs(flying - 5.74) < 0.005
    radii = geometry.bend_radii(geometry.load_river(reference_path).points)
    assert radii.min() < 2.5 < flying and int(np.argmin(radii)) == 144
    for name in ("default", "heldout"):
        assert geometry.bend_radii(geometry.load_river(name).points).min() > flying


# ---------------------------------------------------------------------------------------------
# The env's name comes from the river's content


def _env_name(path, **kw) -> str:
    return synjax.make("River-file-v0", river_path=str(path), obs_mode="state", **kw)[0].name


def test_env_name_from_content(tmp_path):
    """A user's `default.json` used to take the shipped river's env name, so recordings of the
    shipped river replayed on it."""
    from synjax.data.demos import DemoFormatError, Demonstrations, render_observations

    shipped, params = synjax.make("River-v0", obs_mode="state")
    assert shipped.name == "River[default]"
    assert synjax.make("River-heldout-v0", obs_mode="state")[0].name == "River[heldout]"
    moved = _edit(**{"control_points.5": [93.0, 0.0, 28.0, 8.0]})
    user = tmp_path / "user"
    user.mkdir()
    path = _write(user, moved, "default.json")
    env, _ = synjax.make("River-file-v0", river_path=str(path), obs_mode="state")
    assert env.n_segments == shipped.n_segments  # the states would fit: only the name tells
    assert env.name == f"River[default-{geometry.content_digest(moved)[:10]}]"
    state = jax.jit(shipped.reset_state)(jax.random.PRNGKey(0), params)
    states = {k: np.asarray(v)[None] for k, v in vars(state).items() if v is not None}
    demos = Demonstrations(
        obs=np.zeros((1, 12), np.float32),
        act=np.ones((1, 4), np.int64),
        rew=np.zeros(1, np.float32),
        done=np.ones(1, np.int8),
        episode=np.zeros(1, np.int32),
        states=states,
        env_name=shipped.name,
    )
    render_observations(demos, shipped, params)
    with pytest.raises(DemoFormatError, match=r"recorded on 'River\[default\]'"):
        render_observations(demos, env, params)
    # The shipped content is the shipped river, under any file name and description.
    same = _edit(description="my copy")
    assert _env_name(_write(tmp_path, same, "mine.json")) == "River[default]"
    assert _env_name(_write(tmp_path, DEFAULT, "other.json"), segment_length=2) == "River[default]"
    # Overrides make another river; a file edited in place gets its new name.
    assert _env_name(_write(tmp_path, DEFAULT, "d.json"), segment_length=1.0) != shipped.name
    assert synjax.make("River-v0", obs_mode="state", bridges=[])[0].name.startswith(
        "River[default-"
    )
    _write(user, _edit(**{"control_points.5": [94.25, 0.0, 28.0, 8.0]}), "default.json")
    assert _env_name(path) not in (env.name, shipped.name)
    # Without a name key: "river" (ours) or "unity", whatever the file is called.
    nameless = _edit(name=_DROP)
    nameless["control_points"][5] = [93.0, 0.0, 28.0, 8.0]
    assert _env_name(_write(tmp_path, nameless, "a.json")) == _env_name(
        _write(tmp_path, nameless, "b.json")
    )
    assert _env_name(tmp_path / "a.json").startswith("River[river-")
    assert _env_name(_write(tmp_path, _unity(33), "u.json")).startswith("River[unity-")


def test_symlink_loop(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.symlink_to(b)
    b.symlink_to(a)
    assert "symlink loop" in _fails(a, "river_path", "a.json")
    for kw in ({"river_path": str(a)}, {"river": str(a)}):
        with pytest.raises(geometry.RiverFileError, match=r"a\.json.*symlink loop"):
            synjax.make(
                "River-file-v0" if "river_path" in kw else "River-v0", obs_mode="state", **kw
            )
