"""The river generator (`synjax.envs.river.generate`): the same seed gives the same river; 200
generated rivers pass the loader's validation, bend no tighter than their bound and place their
bridges and tributaries where the loader and the rules want them; the scripted follower laps
them; the NumPy reference agrees with the JAX env on them; bad configurations fail in one line
naming the field; the command line writes a file that loads as River-file-v0."""

import json
import subprocess
import sys

import jax
import numpy as np
import pytest
from test_river_reference import ENDINGS, _record  # the reference comparison's recorder

import synjax
from synjax.envs.reference import RiverNP
from synjax.envs.river import env as river_env
from synjax.envs.river import generate as gen
from synjax.envs.river import geometry
from synjax.envs.river.env import RiverEnv
from synjax.envs.river.follower import follower_episodes

N_RIVERS = 200
CONFIG = gen.GeneratorConfig()
# Rivers with two bridges and two tributaries (seed 3) and two bridges and one tributary (9).
LAP_SEEDS = (3, pytest.param(9, marks=pytest.mark.slow))
LAP_STEPS = 1500  # the longest default loop is about 600 m: a lap takes about 1.1 steps a metre
STATE = river_env.EnvParams(obs_mode="state")


@pytest.fixture(scope="module")
def made():
    """{seed: (river file dict, the loader's table of it)} for N_RIVERS seeds."""
    return {s: gen.generate(s) for s in range(N_RIVERS)}


def test_the_same_seed_gives_the_same_river_bit_for_bit(made):
    for seed in (0, 7):
        data = gen.generate_river_data(seed)
        assert gen.river_file_text(data) == gen.river_file_text(made[seed][0])
        again, first = gen.generate_river(seed), made[seed][1]
        for field in ("points", "tangents", "widths", "polygon", "arclength"):
            assert np.array_equal(getattr(again, field), getattr(first, field)), field
        assert again.name == first.name and again.bridges == first.bridges
    names = {river.name for _, river in made.values()}
    assert len(names) == N_RIVERS  # every seed its own river


def test_the_loop_does_not_depend_on_the_bridge_and_tributary_counts(made):
    bare = gen.GeneratorConfig(tributaries=(0, 0), bridges=(0, 0))
    for seed in (1, 3):
        data = gen.generate_river_data(seed, bare)
        assert data["control_points"] == made[seed][0]["control_points"]
        assert data["tributaries"] == [] and data["bridges"] == []
        assert "--tributaries 0 0 --bridges 0 0" in data["description"]


def test_generated_rivers_pass_the_loader_and_stay_in_their_ranges(made):
    lo, hi = CONFIG.width_m
    for seed, (data, river) in made.items():
        if seed < 20:  # the file's text loads as the same table (the loader's)
            loaded = geometry.river_from_dict(json.loads(gen.river_file_text(data)))
            assert np.array_equal(loaded.points, river.points), seed
        assert river.name == geometry.content_name(data)
        assert CONFIG.tributaries[0] <= len(river.tributaries) <= CONFIG.tributaries[1]
        assert CONFIG.bridges[0] <= len(river.bridges) <= CONFIG.bridges[1]
        m = len(data["control_points"])
        assert CONFIG.n_control_points[0] <= m <= CONFIG.n_control_points[1]
        # The spline through the widths overshoots its control points by a few cm at most.
        assert lo - 0.1 <= river.widths.min() and river.widths.max() <= hi + 0.1, seed
        assert abs(river.n_segments - river.length / CONFIG.segment_length_m) < 1
        for b in river.bridges:
            lo_b, hi_b = CONFIG.bridge_deck_bottom_m
            assert lo_b <= b.deck_bottom <= hi_b and b.deck_top == pytest.approx(
                b.deck_bottom + 1.5
            )
    counts = [(len(r.tributaries), len(r.bridges)) for _, r in made.values()]
    assert {t for t, _ in counts} == {0, 1, 2} and {b for _, b in counts} == {0, 1, 2}


def test_every_bend_is_wider_than_the_drone_turns_and_keeps_its_banks(made):
    """The bound on the sampled centreline (the circle through each point and its neighbours,
    the River table's own `bend_radii`) and on the spline itself, over all the seeds."""
    tightest = []
    for seed, (data, river) in made.items():
        need = gen.bend_need(CONFIG, river.widths)
        radii = geometry.bend_radii(river.points)
        assert (radii >= need).all(), (seed, float((radii / need).min()))
        spline, widths = gen.spline_bend_radii(np.asarray(data["control_points"]))
        assert (spline >= gen.bend_need(CONFIG, widths)).all(), seed
        tightest.append(float(radii.min()))
    assert gen.TURN_RADIUS_M == pytest.approx(5.737, abs=1e-3)
    assert min(tightest) >= CONFIG.min_bend_radius_m > gen.TURN_RADIUS_M
    assert min(tightest) < 2 * CONFIG.min_bend_radius_m  # tight bends happen, not only circles


def test_bridges_and_tributaries_are_where_the_rules_want_them(made):
    for seed, (_, river) in made.items():
        s, length = river.arclength, river.length
        mouths = [
            int(np.argmin(np.hypot(*(river.points[:-1, [0, 2]] - t[0, [0, 2]]).T)))
            for t in river.tributaries
        ]
        for b in river.bridges:
            assert gen.SEAM_CLEARANCE_M <= s[b.index] <= length - gen.SEAM_CLEARANCE_M, seed
            for i in mouths:
                gap = abs(s[b.index] - s[i])
                assert min(gap, length - gap) >= gen.MOUTH_CLEARANCE_M, seed
        boxes = geometry.bridge_boxes(river)
        for box in boxes[boxes[:, 9] == geometry.BOX_PIER]:
            a, c = box[6:8], box[[0, 2]]
            b = np.array([a[1], -a[0]])
            corners = [c + sa * box[3] * a + sb * box[5] * b for sa in (1, -1) for sb in (1, -1)]
            assert not geometry.points_in_polygon(np.array(corners), river.polygon).any(), seed
        for t in river.tributaries:
            # Beyond its first 25 m (the mouth) a tributary's water is outside the river.
            along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(t[:, [0, 2]], axis=0).T))])
            far = t[along > 25.0][:, [0, 2]]
            assert not geometry.points_in_polygon(far, river.polygon).any(), seed


def test_n_segments_gives_every_river_the_same_shape():
    config = gen.GeneratorConfig(n_segments=180)
    rivers = [gen.generate_river(s, config) for s in range(8)]
    assert {r.n_segments for r in rivers} == {180}
    assert len({r.length for r in rivers}) == 8


def _laps(river, keys):
    env = RiverEnv(river)
    return (np.asarray(x) for x in follower_episodes(env, STATE, keys, LAP_STEPS))


@pytest.mark.parametrize("seed", LAP_SEEDS)
def test_the_follower_laps_generated_rivers(made, seed):
    river = made[seed][1]
    assert len(river.bridges) == 2
    ret, steps, event, visited = _laps(river, jax.random.split(jax.random.PRNGKey(seed), 4))
    assert (event == river_env.EVENT_LAP).all(), event
    assert (visited == river.n_segments).all()
    np.testing.assert_allclose(ret, 10.0, atol=1e-4)


# About 6 s a river on an idle 2-core machine (each compiles its own program): 20 minutes.
@pytest.mark.slow
def test_the_follower_laps_at_least_95_percent_of_200_rivers(made):
    lapped = []
    for seed, (_, river) in made.items():
        _, _, event, _ = _laps(river, jax.random.split(jax.random.PRNGKey(seed), 2))
        lapped.append(bool((event == river_env.EVENT_LAP).all()))
    failed = [s for s, ok in zip(made, lapped, strict=True) if not ok]
    print(
        f"the follower lapped {sum(lapped)} of {len(lapped)} generated rivers from two "
        f"resets each; not: seeds {failed}"
    )
    assert sum(lapped) >= 0.95 * len(lapped), failed


def _assert_reference_agrees(river, key, n_slots, n_steps):
    """Every recorded step of the JAX env (`_record`: the follower, noisy, idle, bobbing,
    spinning, deck-height and random behaviours) stepped again by `RiverNP` from the same state
    gives the same event, reward, pose and bookkeeping; returns the events seen."""
    s, a, s2, r, term, event = _record(RiverEnv(river), STATE, key, n_slots, n_steps)
    ref = RiverNP(river, boxes=geometry.bridge_boxes(river))

    def ref_step(e, t):
        ref.set_state(
            *s.pos[e, t],
            s.alt[e, t],
            s.yaw[e, t],
            visited=s.visited[e, t],
            progressed=s.progressed[e, t],
            last_pair=tuple(s.last_pair[e, t]),
            idle=s.idle[e, t],
        )
        reward, done, ev, _ = ref.step(a[e, t])
        st = ref.state
        return [ev, done, reward, st.x, st.z, st.alt, st.progressed, *st.last_pair, st.idle], (
            st.visited
        )

    rows, visited = zip(*(ref_step(e, t) for e, t in np.ndindex(*a.shape[:2])), strict=True)
    want = np.asarray(rows, dtype=np.float64).reshape(*a.shape[:2], -1)
    got = np.stack(
        [
            event,
            term,
            r,
            s2.pos[..., 0],
            s2.pos[..., 1],
            s2.alt,
            s2.progressed,
            s2.last_pair[..., 0],
            s2.last_pair[..., 1],
            s2.idle,
        ],
        axis=-1,
    )
    tol = np.array([0, 0, 1e-6, 1e-4, 1e-4, 1e-4, 0, 0, 0, 0])
    same_visits = (np.reshape(visited, s2.visited.shape) == s2.visited).all(-1)
    ok = (np.abs(got - want) <= tol).all(-1) & same_visits
    if not ok.all():
        e, t = np.argwhere(~ok)[0]
        pytest.fail(
            f"slot {e}, step {t}, action {a[e, t]}: (event, terminated, reward, x, z, "
            f"alt, progressed, last pair, idle) JAX {got[e, t]}, reference {want[e, t]}; "
            f"visits the same: {same_visits[e, t]}"
        )
    return set(event.ravel().tolist())


def test_the_numpy_reference_agrees_on_a_generated_river(made):
    seen = _assert_reference_agrees(made[9][1], jax.random.PRNGKey(11), 4, 500)
    assert {river_env.EVENT_BRIDGE, river_env.EVENT_HEADING, river_env.EVENT_LAP} <= seen


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 5, 6])  # two bridges each: every ending happens
def test_the_numpy_reference_agrees_on_more_generated_rivers(made, seed):
    seen = _assert_reference_agrees(made[seed][1], jax.random.PRNGKey(seed), 6, 1200)
    assert seen >= ENDINGS, ENDINGS - seen


BAD_CONFIGS = [
    (dict(width_m=(4.0, 200.0)), "width_m", "the widest river is wider than the loop"),
    (dict(loop_radius_m=(4.0, 8.0)), "width_m", "wider than the loop"),
    (dict(min_bend_radius_m=80.0), "loop_radius_m", "even the largest loop bends tighter"),
    (dict(width_m=(14.0, 4.0)), "width_m", "the range is reversed"),
    (dict(bridges=(2, 1)), "bridges", "the range is reversed"),
    (dict(loop_radius_m=(float("nan"), 70.0)), "loop_radius_m", "must be finite"),
    (dict(meander_amplitude_m=(0.0, float("inf"))), "meander_amplitude_m", "must be finite"),
    (dict(min_bend_radius_m=5.0), "min_bend_radius_m", "turning circle"),
    (dict(n_control_points=(10, 12)), "n_control_points", "4 control points per meander wave"),
    (dict(bridges=(0.5, 1)), "bridges", "expected integers"),
    (dict(tributaries=(True, 2)), "tributaries", "expected integers"),
    (dict(width_m=3.0), "width_m", "expected a range (lo, hi)"),
    (dict(loop_radius_m=(1, 2, 3)), "loop_radius_m", "expected a range (lo, hi)"),
    (dict(width_m=(0.5, 4.0)), "width_m", "twice the drone's 0.5 m box"),
    (
        dict(meander_amplitude_m=(9.0, 12.0), meander_waves=(8, 8), loop_radius_m=(40.0, 45.0)),
        "meander_amplitude_m",
        "even the gentlest draw",
    ),
    (dict(loop_radius_m=(40.0, 900.0)), "loop_radius_m", "world raster"),
    (dict(bridge_deck_bottom_m=(2.0, 6.0)), "bridge_deck_bottom_m", "under the deck"),
    (dict(bridge_deck_bottom_m=(6.0, 13.0)), "bridge_deck_bottom_m", "over it"),
    (dict(n_segments=20), "n_segments", "outside 0.5 to 4 m"),
    (dict(loop_shape=(0.0, 0.5)), "loop_shape", "pinch"),
    (dict(angle_jitter=0.6), "angle_jitter", "angular order"),
    (dict(segment_length_m=0.1), "segment_length_m", "0.45 to 4.0 m"),
    (dict(height_m=(0.0, 1e5)), "height_m", "height limit"),
    (dict(max_draws=0), "max_draws", "at least one draw"),
]


@pytest.mark.parametrize(
    "overrides, field, words", BAD_CONFIGS, ids=[f"{c[1]}-{i}" for i, c in enumerate(BAD_CONFIGS)]
)
def test_bad_configs_fail_in_one_line_naming_the_field(overrides, field, words):
    with pytest.raises(gen.GeneratorConfigError) as e:
        gen.GeneratorConfig(**overrides)
    message = str(e.value)
    assert e.value.field == field and message.startswith(f"GeneratorConfig.{field} = ")
    assert words in message and "\n" not in message


def test_a_config_no_draw_can_meet_fails_in_one_line_naming_the_fields():
    crowded = gen.GeneratorConfig(loop_radius_m=(40.0, 40.0), tributaries=(8, 8), max_draws=3)
    with pytest.raises(ValueError, match=r"no river met the bounds in max_draws = 3 draws") as e:
        gen.generate_river(0, crowded)
    assert "lower tributaries" in str(e.value) and "\n" not in str(e.value)
    for seed in (-1, 1.5, True):
        with pytest.raises(ValueError, match="expected a non-negative integer"):
            gen.generate_river(seed)


def test_the_command_line_writes_a_river_file_that_loads_as_river_file_v0(tmp_path, made):
    out, picture = tmp_path / "r.json", tmp_path / "r.png"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "synjax.envs.river.generate",
            "--seed",
            "7",
            "--out",
            str(out),
            "--picture",
            str(picture),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    assert picture.stat().st_size > 10_000 and picture.read_bytes()[:4] == b"\x89PNG"
    env, _ = synjax.make("River-file-v0", river_path=str(out), obs_mode="state")
    river = made[7][1]
    assert env.name == f"River[{river.name}]" and river.name.startswith("generated-7-")
    for field in ("points", "widths", "polygon"):
        assert np.array_equal(getattr(env.river, field), getattr(river, field)), field
    assert json.loads(out.read_text()) == made[7][0]


def _main_error(capsys, argv) -> str:
    """The one line `error: ...` that `main(argv)` writes, having exited with status 2."""
    try:
        rc = gen.main(argv)
    except SystemExit as e:  # argparse's own errors
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1, (rc, err)
    return err


def test_command_line_errors_are_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "r.json"
    out.write_text("mine")
    assert "exists (pass --overwrite" in _main_error(capsys, ["--out", str(out)])
    assert out.read_text() == "mine"  # nothing deleted that it did not write
    cases = [
        (
            ["--out", str(tmp_path / "a.json"), "--width-m", "14", "4"],
            "--width-m 14.0 4.0: the range is reversed",
        ),
        (
            ["--out", str(tmp_path / "a.json"), "--loop-radius-m", "nan", "70"],
            "--loop-radius-m nan 70.0: must be finite",
        ),
        (["--out", str(tmp_path / "a.json"), "--bridges", "1.5", "2"], "argument --bridges"),
        (["--out", str(tmp_path / "a.json"), "--width-m", "4"], "expected 2 arguments"),
        (["--seed", "x", "--out", str(tmp_path / "a.json")], "argument --seed"),
        (["--seed", "-3", "--out", str(tmp_path / "a.json")], "--seed -3"),
        (["--out", str(tmp_path / "no" / "a.json")], "does not exist"),
        (["--out", str(tmp_path)], "is a directory"),
        ([], "nothing to write"),
        (["--grid", "3", "--out", str(tmp_path / "a.json")], "--grid 3"),
        (
            [
                "--out",
                str(tmp_path / "a.json"),
                "--tributaries",
                "8",
                "8",
                "--loop-radius-m",
                "40",
                "40",
                "--max-draws",
                "2",
            ],
            "no river met the bounds",
        ),
    ]
    for argv, words in cases:
        assert words in _main_error(capsys, argv), argv
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
    assert gen.main(["--out", str(out), "--overwrite", "--seed", "2"]) == 0
    assert json.loads(out.read_text()) == gen.generate_river_data(2)
