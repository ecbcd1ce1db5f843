"""`python -m synjax.teleop`: the session's recording protocol, the file it writes, the HTTP
endpoints, the command line's errors, and one run of the page in a real browser (Chromium)."""

from __future__ import annotations

import json
import shutil
import socket
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from synjax.data import load_demonstrations
from synjax.teleop import (
    ActionError,
    TeleopEngine,
    TeleopError,
    TeleopSession,
    browser,
    parse_action,
)
from synjax.teleop.cli import main, read_address
from synjax.teleop.server import TeleopServer, encode_png

YAW = ([1, 0, 1, 1], [1, 2, 1, 1])  # turns: never leave the volume from a reset pose


@pytest.fixture(scope="module")
def river() -> TeleopEngine:
    return TeleopEngine("River-v0", img_size=32)


@pytest.fixture(scope="module")
def cliff() -> TeleopEngine:
    return TeleopEngine("CliffCircular-v0")


def test_parse_action_names_the_bad_value():
    dims, names = (3, 3, 3, 3), ("altitude", "yaw", "forward", "sideways")
    assert parse_action([1, 0, 2, 1], dims, names).tolist() == [1, 0, 2, 1]
    assert parse_action(3, (5,)).tolist() == 3
    assert parse_action([4], (5,)).tolist() == 4
    with pytest.raises(ActionError, match=r"branch 1 \(yaw\) has 5: out of range; expected a list "
                                          r"of 4 integers"):  # fmt: skip
        parse_action([1, 5, 1, 1], dims, names)
    for bad in ([1, 1, 1], "up", [1, 1.5, 1, 1], [True, 1, 1, 1], None):
        with pytest.raises(ActionError, match=r"action .*: expected a list of 4 integers"):
            parse_action(bad, dims, names)
    with pytest.raises(ActionError, match=r"action 7: out of range; expected an integer 0\.\.4"):
        parse_action(7, (5,))


def test_river_trajectories_are_recorded_with_their_states(river, tmp_path):
    out = tmp_path / "demos.npz"
    s = TeleopSession(river, out, traj_len=3, seed=0)
    start = s.snapshot()
    s.step([1, 1, 1, 1])  # idle: stepped (the idle counter grows), not recorded
    assert s.snapshot()["traj_steps"] == 0 and s.snapshot()["time"] == 1
    for a in (YAW[0], YAW[0], YAW[1]):
        s.step(a)
    v = s.snapshot()
    assert v["recorded"] == 1 and v["recorded_steps"] == 3 and v["traj_steps"] == 0
    assert v["last_end"] == "trajectory length reached (3 steps)" and v["time"] == 0
    assert not np.array_equal(v["frame"], start["frame"])  # a new random start
    demos = load_demonstrations(out, obs_dim=12, action_dims=(3, 3, 3, 3))
    assert demos.n_episodes == 1 and demos.act.tolist() == [YAW[0], YAW[0], YAW[1]]
    assert demos.env_name == "River[default]" and set(demos.states) == set(river.state_shapes)
    assert demos.states["idle"][0] == 1  # the state before each action: after the idle step
    np.testing.assert_allclose(demos.states["yaw"][1:] - demos.states["yaw"][:-1], [-10, -10],
                               atol=1e-4)  # fmt: skip
    # The states rebuild the river's: observed in the state mode, they give the stored rows
    # (test_recording_serves_the_rgb_mode renders the camera frames from them too).
    import synjax
    from synjax.data.demos import render_observations

    env, params = synjax.make("River-v0", obs_mode="state")
    np.testing.assert_allclose(render_observations(demos, env, params), demos.obs, atol=1e-6)
    s.close()
    # A second session continues the file: its trajectories are appended, episodes numbered on.
    s2 = TeleopSession(river, out, traj_len=2, seed=1)
    assert s2.snapshot()["total_trajectories"] == 1
    for a in (YAW[1], YAW[1]):
        s2.step(a)
    s2.close()
    demos = load_demonstrations(out, obs_dim=12, action_dims=(3, 3, 3, 3))
    assert demos.episode_lengths().tolist() == [3, 2] and demos.episode.tolist() == [0, 0, 0, 1, 1]


@pytest.mark.slow  # a camera compile more (about 2 s); the state mode above covers the states
def test_recording_serves_the_rgb_mode(river, tmp_path):
    """The observations the trainer renders from a recording in the rgb mode are the frames the
    page showed before each recorded action."""
    import synjax
    from synjax.data.demos import render_observations

    s = TeleopSession(river, tmp_path / "d.npz", traj_len=2, seed=0)
    frames = []
    for a in YAW:
        frames.append(s.snapshot()["frame"])
        s.step(a)
    s.close()
    demos = load_demonstrations(tmp_path / "d.npz")
    env, params = synjax.make("River-v0", img_size=32)
    rendered = render_observations(demos, env, params)
    np.testing.assert_array_equal(rendered.astype(np.uint8), np.stack(frames))


def _fall(session: TeleopSession) -> None:
    """Walk up until the episode ends (a cliff: the border is at most 10 rows up)."""
    before = session.episodes
    for _ in range(12):
        session.step(1)
        if session.episodes > before:
            return
    raise AssertionError("never fell")


def test_failed_trajectories_discarded_or_kept(cliff, tmp_path):
    out = tmp_path / "cliff.npz"
    s = TeleopSession(cliff, out, traj_len=None, seed=3)
    s.step(0)  # the no-op is idle: not recorded
    assert s.snapshot()["traj_steps"] == 0
    _fall(s)
    v = s.snapshot()
    assert v["discarded"] == 1 and v["recorded"] == 0 and v["last_end"] == "fell off a cliff"
    assert not out.exists()
    s.set_keep_failed(True)
    _fall(s)
    s.close()
    demos = load_demonstrations(out, obs_dim=25, action_dims=(5,))
    assert demos.n_episodes == 1 and demos.rew[-1] == -100 and set(demos.act.tolist()) == {1}
    assert set(demos.states) == {"pos", "extra", "visited", "time"}


def test_one_server_per_file_and_files_of_other_envs_refused(cliff, river, tmp_path):
    out = tmp_path / "cliff.npz"
    s = TeleopSession(cliff, out, traj_len=1, seed=0)
    with pytest.raises(TeleopError, match="another teleop server .* is recording into this file"):
        TeleopSession(cliff, out, traj_len=1, seed=0)
    s.step(1)
    s.close()
    before = out.read_bytes()
    with pytest.raises(TeleopError, match=r"holds states of 'CliffCircular-v0'.*choose another"):
        TeleopSession(river, out, traj_len=1, seed=0)
    assert out.read_bytes() == before  # nothing changed
    scripted = tmp_path / "scripted.npz"
    demos = load_demonstrations(out)
    type(demos)(obs=demos.obs, act=demos.act, rew=demos.rew, done=demos.done,
                episode=demos.episode).save(scripted)  # fmt: skip
    with pytest.raises(TeleopError, match="has no recorded states"):
        TeleopSession(cliff, scripted, traj_len=1, seed=0)
    TeleopSession(cliff, out, traj_len=1, seed=0).close()  # the lock went with its session


def _serve(session: TeleopSession) -> TeleopServer:
    server = TeleopServer(0)
    server.session = session
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def _request(url: str, body: bytes | None = None) -> tuple[int, dict]:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, data=body), timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_http_endpoints(cliff, tmp_path):
    s = TeleopSession(cliff, tmp_path / "c.npz", traj_len=2, seed=0)
    server = _serve(s)
    try:
        url = server.url
        with urllib.request.urlopen(url, timeout=30) as r:
            assert b"synjax teleop" in r.read()
        code, meta = _request(url + "meta")
        assert code == 200 and meta["kind"] == "cliff" and meta["keys"][1]["key"] == "ArrowUp"
        code, view = _request(url + "state")
        assert view["frame"].startswith("data:image/png;base64,") and view["grid"] is not None
        code, view = _request(url + "step", b'{"action": 0}')  # no move: never fatal
        assert code == 200 and view["last_action"] == [0] and view["time"] == 1
        for body, match in ((b'{"action": 9}', "action 9: out of range; expected an integer 0..4"),
                            (b'{"action": [1, 2]}', "expected an integer 0..4"),
                            (b'{"move": 1}', 'expected {"action": ...}'),
                            (b"up", "the request body is not JSON")):  # fmt: skip
            code, err = _request(url + "step", body)
            assert code == 400 and match in err["error"], err
        assert _request(url + "state")[1]["time"] == 1  # nothing was stepped
        code, view = _request(url + "options", b'{"keep_failed": true}')
        assert code == 200 and view["keep_failed"]
        assert _request(url + "options", b'{"keep_failed": 1}')[0] == 400
        code, err = _request(url + "nope")
        assert code == 404 and "expected GET /, /meta, /state" in err["error"]
        assert _request(url + "reset", b"{}")[1]["time"] == 0
    finally:
        server.shutdown()
        server.server_close()
        s.close()


def test_cli_errors_are_one_line(tmp_path, capsys):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        out = tmp_path / "d.npz"
        assert main(["--env", "CliffCircular-v0", "--port", str(port), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"error: port {port} on 127.0.0.1 is in use" in err and "--port 0" in err
        assert "Traceback" not in err and not out.exists()
    finally:
        busy.close()
    bad = tmp_path / "river.json"
    bad.write_text('{"control_points": [[0, 0, 0, 5]]}')
    assert main(["--river-path", str(bad), "--out", str(tmp_path / "r.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: river file '{bad}': len(control_points) = 1")
    assert err.count("\n") == 1
    assert main(["--env", "CartPole-v1", "--out", str(tmp_path / "x.npz")]) == 2
    assert "the teleop knows River ids" in capsys.readouterr().err


@pytest.mark.slow  # a fresh process (JAX's import, a compile): the in-process tests cover the rest
def test_cli_serves_until_sigterm(tmp_path):
    """`python -m synjax.teleop` prints its address, answers, and ends on SIGTERM with status 0
    and its last line, the file's lock released."""
    import signal
    import subprocess
    import sys

    out = tmp_path / "c.npz"
    proc = subprocess.Popen([sys.executable, "-m", "synjax.teleop", "--env", "CliffCircular-v0",
                             "--port", "0", "--seed", "0", "--traj-len", "1", "--out", str(out)],
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        url = read_address(proc.stdout)
        assert url is not None
        assert _request(url + "step", b'{"action": 1}')[0] == 200
    finally:
        proc.send_signal(signal.SIGTERM)
        rest = proc.communicate(timeout=60)[0]
    assert proc.returncode == 0 and "teleop: stopped" in rest
    assert not out.with_name("c.npz.lock").exists()


def test_png_encoder_round_trips():
    import matplotlib.image as mpimg

    img = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    path = Path(tempfile.mkdtemp()) / "x.png"
    path.write_bytes(encode_png(img))
    np.testing.assert_array_equal((mpimg.imread(path)[..., :3] * 255).round().astype(np.uint8), img)
    shutil.rmtree(path.parent)


def test_page_in_a_real_browser(river, tmp_path):
    """Load the page, press keys (one, a held one, two at once), see the frame and the counters
    change, record two trajectories of 3 steps and load the file."""
    if browser.missing():
        pytest.skip(browser.missing())
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    out = tmp_path / "demos.npz"
    session = TeleopSession(river, out, traj_len=3, seed=0)
    server = _serve(session)
    driver = browser.headless_chromium()
    try:
        driver.get(server.url)

        def text(element_id: str) -> str:
            return driver.find_element(By.ID, element_id).text

        def wait(predicate, what: str) -> None:
            deadline = time.time() + 20
            while not predicate():
                assert time.time() < deadline, f"timed out waiting for {what}"
                time.sleep(0.05)

        body = driver.find_element(By.TAG_NAME, "body")
        wait(lambda: body.get_attribute("data-ready") == "1", "the page")
        assert "W" in text("keys") and "altitude" in text("keys")
        steps = lambda: int(body.get_attribute("data-steps"))  # noqa: E731 (views rendered)
        frame = lambda: driver.find_element(By.ID, "frame").get_attribute("src")  # noqa: E731

        def press(key: str) -> None:
            n = steps()
            ActionChains(driver).send_keys(key).perform()
            wait(lambda: steps() > n, f"the step of {key!r}")

        first = frame()
        press("a")
        assert frame() != first and text("traj") == "1 / 3 steps" and text("action") == "[1,0,1,1]"
        # A key held down: auto-repeat is ignored, and the page says so.
        driver.execute_script(
            "document.dispatchEvent(new KeyboardEvent('keydown', {key: 'a', repeat: true}))")
        wait(lambda: "held down" in text("note"), "the held-key note")
        assert text("traj") == "1 / 3 steps"
        # Two keys at once: D held, then I: one action, yaw right and forward.
        ActionChains(driver).key_down("d").perform()
        wait(lambda: text("action") == "[1,2,1,1]", "D")
        n = steps()
        ActionChains(driver).send_keys("i").perform()
        wait(lambda: steps() > n, "D+I")
        ActionChains(driver).key_up("d").perform()
        assert text("action") == "[1,2,0,1]"
        for key in "ad" * 5:  # turns only: safe from any pose
            if text("recorded") == "2":
                break
            press(key)
        assert text("recorded") == "2" and text("rows") == "6"
        assert "saved (3 steps" in text("message")
    finally:
        driver.quit()
        server.shutdown()
        server.server_close()
        session.close()
    demos = load_demonstrations(out, obs_dim=12, action_dims=(3, 3, 3, 3))
    assert demos.n_episodes == 2 and demos.episode_lengths().tolist() == [3, 3]
    assert demos.states is not None and demos.states["visited"].shape == (6, river.n_track)

