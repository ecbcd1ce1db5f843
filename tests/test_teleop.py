"""`python -m synjax.teleop`: the session's recording protocol, the file it writes, the HTTP
endpoints, the command line's errors, and one run of the page in a real browser (Chromium)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import tempfile
import threading
import time
import urllib.error
import urllib.parse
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
from synjax.teleop.server import MAX_BODY, TeleopServer, encode_png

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
    with pytest.raises(
        ActionError,
        match=r"branch 1 \(yaw\) has 5: out of range; expected a list "
        r"of 4 integers",
    ):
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
    np.testing.assert_allclose(
        demos.states["yaw"][1:] - demos.states["yaw"][:-1], [-10, -10], atol=1e-4
    )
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


BANK = {"n_rivers": 3, "river_seed": 8, "world_res": 1.0}  # river 1: seed 9, two bridges


def test_a_bank_river_is_flown_and_recorded_as_its_river_file(tmp_path):
    """`--env River-procgen-v0 --river 1`: river 1 of the bank alone, its map and bridges on the
    page; the recording carries that river's name, so a River-file-v0 run of the generated
    river's file renders it (its state mode gives the stored rows)."""
    import synjax
    from synjax.data.demos import render_observations
    from synjax.envs.river import generate

    engine = TeleopEngine("River-procgen-v0", img_size=16, env_kwargs=BANK, river="1")
    name = f"River[{generate.generate_river(9).name}]"
    assert engine.env.name == name and engine.title == f"River-procgen-v0 river 1 ({name})"
    s = TeleopSession(engine, tmp_path / "d.npz", traj_len=2, seed=0)
    server = TeleopServer(0)
    server.session = s
    meta = server.meta()
    server.server_close()
    assert meta["title"] == engine.title and meta["map"].startswith("data:image/png;base64,")
    assert len(meta["bridges"]) == len(engine.env.world.boxes) >= 2  # decks and piers
    for a in YAW:
        s.step(a)
    s.close()
    assert s.recorded == 1
    demos = load_demonstrations(tmp_path / "d.npz", obs_dim=12, action_dims=(3, 3, 3, 3))
    assert demos.env_name == name
    path = tmp_path / "r.json"
    generate.write_river_file(generate.generate_river_data(9), path)
    env, params = synjax.make("River-file-v0", river_path=path, obs_mode="state")
    np.testing.assert_allclose(render_observations(demos, env, params), demos.obs, atol=1e-6)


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
    type(demos)(
        obs=demos.obs, act=demos.act, rew=demos.rew, done=demos.done, episode=demos.episode
    ).save(scripted)
    with pytest.raises(TeleopError, match="has no recorded states"):
        TeleopSession(cliff, scripted, traj_len=1, seed=0)
    TeleopSession(cliff, out, traj_len=1, seed=0).close()  # the lock went with its session


def _serve(session: TeleopSession) -> TeleopServer:
    server = TeleopServer(0)
    server.session = session
    threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True).start()
    return server


@pytest.fixture
def served(cliff, tmp_path):
    """A CliffCircular session (trajectories of 2 steps) behind a running server."""
    session = TeleopSession(cliff, tmp_path / "c.npz", traj_len=2, seed=0)
    server = _serve(session)
    yield server, session
    server.shutdown()
    server.server_close()
    session.close()


def _request(address: str, path: str, body: bytes | None = None) -> tuple[int, dict]:
    """`path` of the server at `address` (the printed one, with its token), as the page asks:
    the token in its header, a body as JSON."""
    parts = urllib.parse.urlsplit(address)
    token = urllib.parse.parse_qs(parts.query)["token"][0]
    headers = {"X-Synjax-Token": token, "Content-Type": "application/json"}
    request = urllib.request.Request(f"http://{parts.netloc}/{path}", data=body, headers=headers)
    try:
        with urllib.request.urlopen(request, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_http_endpoints(served, capsys):
    server, s = served
    url = server.url
    assert url == f"http://127.0.0.1:{server.server_address[1]}/?token={server.token}"
    server.verbose = True  # the request log shows the page's address without its token
    with urllib.request.urlopen(url, timeout=30) as r:
        assert b"synjax teleop" in r.read()
        assert "frame-ancestors 'none'" in r.headers["Content-Security-Policy"]
    server.verbose = False
    log = capsys.readouterr().err
    assert '"GET /?token=<token> HTTP/1.1" 200' in log and server.token not in log, log
    code, meta = _request(url, "meta")
    assert code == 200 and meta["kind"] == "cliff" and meta["keys"][1]["key"] == "ArrowUp"
    code, view = _request(url, "state")
    assert view["frame"].startswith("data:image/png;base64,") and view["grid"] is not None
    code, view = _request(url, "step", b'{"action": 0}')  # no move: never fatal
    assert code == 200 and view["last_action"] == [0] and view["time"] == 1
    for body, match in (
        (b'{"action": 9}', "action 9: out of range; expected an integer 0..4"),
        (b'{"action": [1, 2]}', "expected an integer 0..4"),
        (b'{"move": 1}', 'expected {"action": ...}'),
        (b"up", "the request body is not JSON"),
    ):
        code, err = _request(url, "step", body)
        assert code == 400 and match in err["error"], err
    assert _request(url, "state")[1]["time"] == 1  # nothing was stepped
    code, view = _request(url, "options", b'{"keep_failed": true}')
    assert code == 200 and view["keep_failed"]
    assert _request(url, "options", b'{"keep_failed": 1}')[0] == 400
    code, err = _request(url, "nope")
    assert code == 404 and "expected GET /, /meta, /state" in err["error"]
    assert _request(url, "reset", b"{}")[1]["time"] == 0


# -- what other programs and pages may send (synjax issue 42; docs/security.md) ----------------


def _http(server: TeleopServer, head: str, body: bytes = b"", **headers: str) -> bytes:
    """A raw request: `head` ("POST /step"), the served Host unless `headers` has one (None: no
    Host), `headers` (underscores as dashes), `body` with its Content-Length unless given."""
    fields = {"Host": f"127.0.0.1:{server.server_address[1]}"}
    if body:
        fields["Content-Length"] = str(len(body))
    fields.update({k.replace("_", "-"): v for k, v in headers.items()})
    lines = [f"{head} HTTP/1.1"] + [f"{k}: {v}" for k, v in fields.items() if v is not None]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


def _exchange(server: TeleopServer, data: bytes) -> list[tuple[int, dict[str, str], bytes]]:
    """Send `data` on one connection and read until the server closes it: every response,
    as (status, headers with lower-case names, body)."""
    with socket.create_connection(server.server_address[:2], timeout=10) as sock:
        sock.sendall(data)
        chunks = []
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    raw, responses = b"".join(chunks), []
    while raw:
        head, _, raw = raw.partition(b"\r\n\r\n")
        status, *lines = head.decode("latin-1").split("\r\n")
        fields = {k.lower(): v for k, v in (line.split(": ", 1) for line in lines)}
        n = int(fields["content-length"])
        responses.append((int(status.split()[1]), fields, raw[:n]))
        raw = raw[n:]
    return responses


def _refused(server: TeleopServer, data: bytes, code: int, match: str) -> tuple[dict, bytes]:
    """`data` is answered with one `code` refusal naming `match`, and the connection closed:
    its headers and body."""
    responses = _exchange(server, data)
    assert [r[0] for r in responses] == [code], responses
    status, fields, body = responses[0]
    assert fields["connection"] == "close" and match in json.loads(body)["error"], responses
    return fields, body


def _token(server: TeleopServer) -> dict[str, str]:
    return {"X_Synjax_Token": server.token}


def test_cross_origin_requests_are_refused(served):
    """A page of another site may POST text/plain without a preflight: each of Origin,
    Sec-Fetch-Site, the token and the content type refuses it on its own."""
    server, session = served
    served_origin = f"http://127.0.0.1:{server.server_address[1]}"
    step = b'{"action": 1}'
    _refused(
        server,
        _http(
            server,
            "POST /step",
            step,
            Origin="http://evil.example",
            Content_Type="text/plain;charset=UTF-8",
        ),
        403,
        "Origin 'http://evil.example': expected " + served_origin,
    )
    json_with_token = {"Content_Type": "application/json", **_token(server)}
    for headers, match in (
        ({"Origin": "http://evil.example"}, "Origin 'http://evil.example'"),
        ({"Origin": "null"}, "Origin 'null'"),
        ({"Origin": "http://127.0.0.1:1"}, "Origin 'http://127.0.0.1:1'"),
        ({"Sec_Fetch_Site": "cross-site"}, "Sec-Fetch-Site 'cross-site'"),
        ({"Sec_Fetch_Site": "same-site"}, "Sec-Fetch-Site 'same-site'"),
    ):
        _refused(
            server, _http(server, "POST /step", step, **json_with_token, **headers), 403, match
        )
    responses = _exchange(
        server,
        _http(
            server,
            "POST /step",
            step,
            Content_Type="text/plain",
            Connection="close",
            **_token(server),
        ),
    )
    assert responses[0][0] == 415, responses
    assert "Content-Type 'text/plain': expected application/json" in responses[0][2].decode()
    assert session.snapshot()["time"] == 0  # nothing stepped
    # The page's own request, from the served origin, is served (charset allowed).
    responses = _exchange(
        server,
        _http(
            server,
            "POST /step",
            step,
            Origin=served_origin,
            Sec_Fetch_Site="same-origin",
            Connection="close",
            Content_Type="application/json; charset=utf-8",
            **_token(server),
        ),
    )
    assert responses[0][0] == 200 and session.snapshot()["time"] == 1


def test_foreign_host_is_refused(served):
    """A DNS-rebinding page reaches the server under its own name: only the served Host
    values are answered, and a refusal reveals nothing of the session."""
    server, session = served
    port = server.server_address[1]
    for host in ("evil.example", f"evil.example:{port}", "127.0.0.1:1", f"127.0.0.2:{port}"):
        _, body = _refused(
            server,
            _http(server, "GET /meta", Host=host, **_token(server)),
            403,
            f"Host '{host}': expected 127.0.0.1:{port} or localhost:{port}",
        )
        assert str(session.out) not in body.decode() and b"Cliff" not in body
    _refused(
        server, _http(server, "GET /meta", Host=None, **_token(server)), 403, "Host header missing"
    )
    _refused(server, _http(server, "GET /", Host="evil.example"), 403, "DNS-rebinding")
    responses = _exchange(
        server,
        _http(server, "GET /meta", Host=f"localhost:{port}", Connection="close", **_token(server)),
    )
    assert responses[0][0] == 200 and json.loads(responses[0][2])["seed"] == 0


def _embedded_reset(server: TeleopServer) -> bytes:
    """A request that resets the session if it is ever parsed."""
    return _http(
        server,
        "POST /reset",
        b"{}",
        Content_Type="application/json",
        Connection="close",
        **_token(server),
    )


def test_unread_bodies_are_never_parsed_as_requests(served):
    """A body refused before it was read (too long, chunked, of unknown length, on a GET or an
    unknown method) ends the connection: the request inside it does not run."""
    server, session = served
    reset = _embedded_reset(server)
    post = {"Content_Type": "application/json", **_token(server)}
    session.step(1)
    assert _exchange(server, reset)[0][0] == 200 and session.snapshot()["time"] == 0  # it works

    session.step(1)
    oversized = reset + b" " * (MAX_BODY + 1 - len(reset))
    _refused(
        server,
        _http(server, "POST /step", oversized, **post),
        413,
        f"Content-Length {MAX_BODY + 1}: expected at most {MAX_BODY} bytes",
    )
    chunked = f"{len(reset):x}\r\n".encode() + reset + b"\r\n0\r\n\r\n"
    for te in ("chunked", "gzip, chunked"):
        _refused(
            server,
            _http(server, "POST /step", chunked, Transfer_Encoding=te, **post),
            411,
            f"Transfer-Encoding '{te}': expected none; send the body with a Content-Length",
        )
    # A length and a coding at once (request smuggling) is refused for the coding.
    _refused(
        server,
        _http(server, "POST /step", reset, Transfer_Encoding="chunked", Content_Length="0", **post),
        411,
        "Transfer-Encoding 'chunked'",
    )
    two_lengths = (
        _http(server, "POST /options", **post).replace(
            b"\r\n\r\n", b"\r\nContent-Length: 0\r\nContent-Length: 1\r\n\r\n"
        )
        + reset
    )
    _refused(server, two_lengths, 400, "Content-Length given 2 times: expected one")
    for bad in ("+5", "1_0", "-1", "5, 5"):
        _refused(
            server,
            _http(server, "POST /step", reset, Content_Length=bad, **post),
            400,
            f"Content-Length {bad!r}: expected a number of bytes",
        )
    _refused(
        server, _http(server, "GET /state", reset, **_token(server)), 400, "GET /state with a body"
    )
    # Methods the server does not serve (a CORS preflight included): 501, closed, no CORS grant.
    for head in ("PUT /step", "DELETE /reset", "OPTIONS /step"):
        fields, _ = _refused(
            server,
            _http(
                server,
                head,
                reset,
                Origin="http://evil.example",
                Access_Control_Request_Method="POST",
            ),
            501,
            f"method '{head.split()[0]}' is not served",
        )
        assert not any(k.startswith("access-control") for k in fields), fields
    assert session.snapshot()["time"] == 1  # no reset ran


def test_every_endpoint_needs_the_token(served):
    """Without this run's token (header missing, wrong, or in the query, where it does not
    count) every endpoint but the page is refused, and nothing changes."""
    server, session = served
    session.step(1)
    before = session.snapshot()
    post = {"Content_Type": "application/json"}
    wrong = server.token[:-1] + ("A" if server.token[-1] != "A" else "B")
    for head, body in (
        ("GET /meta", b""),
        ("GET /state", b""),
        ("POST /step", b'{"action": 1}'),
        ("POST /reset", b"{}"),
        ("POST /options", b'{"keep_failed": true}'),
    ):
        headers = post if head.startswith("POST") else {}
        requests = (
            _http(server, head, body, **headers),
            _http(server, f"{head}?token={server.token}", body, **headers),
            _http(server, head, body, X_Synjax_Token=wrong, **headers),
            _http(server, head, body, X_Synjax_Token="x", **headers),
        )
        # One connection: a refusal after the body was read keeps it, and in step.
        responses = _exchange(
            server, b"".join(requests) + _http(server, "GET /nope", Connection="close")
        )
        assert [r[0] for r in responses] == [403, 403, 403, 403, 404], (head, responses)
        errors = [json.loads(r[2])["error"] for r in responses[:4]]
        assert all("without the X-Synjax-Token header" in e for e in errors[:2]), errors
        assert all("X-Synjax-Token is not this run's token" in e for e in errors[2:]), errors
        assert server.token not in "".join(errors)
    after = session.snapshot()
    assert after["time"] == before["time"] == 1 and after["keep_failed"] is False
    # The page itself is served without the token (it asks for the printed address).
    responses = _exchange(server, _http(server, "GET /", Connection="close"))
    assert responses[0][0] == 200 and b"synjax teleop" in responses[0][2]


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
    assert (
        "--env CartPole-v1: the teleop has no page for it; it knows CliffCircular-v0, River-file-v0"
        in capsys.readouterr().err
    )


def test_cli_bank_errors_name_the_river_and_the_range(tmp_path, capsys):
    """A bank without --river, a bad --river, --river on one river, a bad --env-kwargs: one
    line each, status 2, nothing written."""
    out = str(tmp_path / "d.npz")
    expected = "expected an int in 0..2 (its 3 rivers; n_rivers, river_seed and split in"
    for river, items, line in (
        ([], [], f"--env River-procgen-v0 flies one river of its bank: give --river I, {expected}"),
        (["3"], [], f"--river 3 for River-procgen-v0: {expected}"),
        (["x"], [], f"--river x for River-procgen-v0: {expected}"),
        (["1"], ["obs_mode=state"], "--env-kwargs obs_mode='state': the teleop sets it"),
        (["1"], ["split=val"], "split = 'val': expected one of ('train', 'test')"),
        (["1"], ["river_seed"], "--env-kwargs item 'river_seed': expected KEY=VALUE"),
        (["1"], ["randomize=true"], "--env-kwargs randomize=True: the teleop flies and records"),
    ):
        argv = ["--env", "River-procgen-v0", "--out", out, "--env-kwargs", "n_rivers=3", *items]
        assert main(argv + (["--river", *river] if river else [])) == 2, (river, items)
        err = capsys.readouterr().err
        assert err.startswith(f"error: {line}") and err.count("\n") == 1, err
    assert main(["--env", "River-v0", "--river", "1", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "--river 1: River-v0 has one river; --river picks one of the rivers of River-pro" in err
    assert not list(tmp_path.iterdir())


def test_cli_refuses_an_unwritable_out_and_a_huge_img_size(tmp_path, capsys):
    """Each is one line and status 2, before the env is built (no lock file, no allocation)."""
    missing = tmp_path / "nope"
    a_file = tmp_path / "f"
    a_file.write_text("")
    for out, match in (
        (missing / "x.npz", f"the directory {missing} does not exist"),
        (a_file / "x.npz", f"{a_file} is not a directory"),
        (tmp_path, "is a directory: expected the path of a .npz file"),
    ):
        assert main(["--env", "CliffCircular-v0", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err == f"error: --out {out}: " + err.split(": ", 2)[2] and match in err, err
        assert err.count("\n") == 1 and "Traceback" not in err
    assert not missing.exists() and not list(tmp_path.glob("*.lock"))
    assert main(["--img-size", "100000", "--out", str(tmp_path / "r.npz")]) == 2
    assert capsys.readouterr().err == (
        "error: --img-size 100000: expected 8 to 512 pixels (the page shows the frame at "
        "400 x 400; the render's memory grows with the square of the side)\n"
    )


def test_cli_refuses_an_out_it_cannot_write(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if os.access(locked, os.W_OK):
        pytest.skip("the directory's permissions do not bind this user (root)")
    assert main(["--env", "CliffCircular-v0", "--out", str(locked / "x.npz")]) == 2
    assert f"cannot write in the directory {locked} (permission denied)" in capsys.readouterr().err


def test_read_address_keeps_the_token():
    line = "teleop: CliffCircular-v0 at http://127.0.0.1:8765/?token=a-B_9 (whole episodes, ...)"
    assert read_address(["teleop: preparing ...", line]) == "http://127.0.0.1:8765/?token=a-B_9"
    assert read_address(["teleop: preparing ..."]) is None


@pytest.mark.slow  # a fresh process (JAX's import, a compile): the in-process tests cover the rest
def test_cli_serves_until_sigterm(tmp_path):
    """`python -m synjax.teleop` prints its address, answers, and ends on SIGTERM with status 0
    and its last line, the file's lock released."""
    import signal
    import subprocess
    import sys

    out = tmp_path / "c.npz"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "synjax.teleop",
            "--env",
            "CliffCircular-v0",
            "--port",
            "0",
            "--seed",
            "0",
            "--traj-len",
            "1",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        url = read_address(proc.stdout)
        assert url is not None and "/?token=" in url
        assert _request(url, "step", b'{"action": 1}')[0] == 200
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

        def text(element_id: str) -> str:
            return driver.find_element(By.ID, element_id).text

        def wait(predicate, what: str) -> None:
            deadline = time.time() + 20
            while not predicate():
                assert time.time() < deadline, f"timed out waiting for {what}"
                time.sleep(0.05)

        # Opened without its token, the page says which address to open, and asks nothing.
        driver.get(server.origin + "/")
        wait(lambda: "this address has no token" in text("note"), "the missing-token note")
        assert f"{server.origin}/?token=..." in text("note") and text("out") == ""
        driver.get(server.url)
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
            "document.dispatchEvent(new KeyboardEvent('keydown', {key: 'a', repeat: true}))"
        )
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
