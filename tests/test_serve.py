"""`rdsl serve`: a real server process, reached over HTTP and WebSocket at 127.0.0.1."""

from __future__ import annotations

import json
import random
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

from rdsl.runtime import dialogue_log as L
from rdsl.runtime.session import Session

from runtime_helpers import ARM, game
from serve_helpers import ROOT, TIMEOUT, Child, Server, wizard


@pytest.fixture
def server(tmp_path):
    s = Server(str(ARM), "--log", str(tmp_path / "logs"))
    yield s
    s.stop()


def play_to_the_end(server: Server, name: str, seed: int, limit: int = 200) -> dict:
    child, rng = Child(random.Random(seed)), random.Random(seed + 1)
    status, out = server.request("GET", f"/api/sessions/{name}")
    step = out["step"]
    for _ in range(limit):  # bounded: an arm game takes 23 turns this way
        if step["done"]:
            return step
        act = wizard(step["allowed"], rng)
        status, out = server.request("POST", f"/api/sessions/{name}/turns", {"heard": child.answer(act), "act": act})
        assert status == 200, out
        step = out["step"]
    raise AssertionError("no end in sight")


def test_a_robot_side_script_plays_a_whole_game_and_its_log_replays(server, tmp_path):
    status, out = server.request("POST", "/api/sessions", {"policy": False, "seed": 5})
    assert status == 201 and out["session"] == "000001" and out["step"]["turn"] == 0
    step = play_to_the_end(server, "000001", 0)
    assert step["goal"] and step["turn"] == 23 and step["act"] is None and step["reward"] is None
    path = tmp_path / "logs" / "000001.jsonl"
    log = L.read_log(path, game("arm"))
    assert log.header["seed"] == 5 and log.header["live"] and len(log.turns) == 23 and log.done
    assert [r["turn"] for r in log.turns] == list(range(1, 24))
    status, text = server.request("GET", "/api/sessions/000001/log")
    assert [json.loads(x) for x in text.splitlines()] == [log.header, *log.turns]
    replayed = Session.resume(path, game("arm"))
    assert replayed.current().state == step["state"] and replayed.done
    replayed.close()


def bad(server, name, body=None, raw=None):
    before = server.request("GET", f"/api/sessions/{name}")[1]
    status, out = server.request("POST", f"/api/sessions/{name}/turns", body, raw=raw)
    after = server.request("GET", f"/api/sessions/{name}")[1]
    assert after == before, "a refused turn changed the session"
    return status, out["error"] if isinstance(out, dict) else out


@pytest.mark.parametrize("body, raw, status, message", [
    ({"heard": [{"channel": "radio", "act": "Silence()", "confidence": 0.5}]}, None, 400, "unknown channel 'radio'"),
    ({"heard": [{"channel": "speech", "act": "Move(Jump)", "confidence": 0.5}]}, None, 400, "unknown user act"),
    ({"heard": [{"channel": "gesture", "act": "Provide(YourTurn)", "confidence": 0.5}]}, None, 400,
     "does not carry"),
    ({"heard": [{"channel": "speech", "act": "Provide(YourTurn)", "confidence": 2}]}, None, 400,
     "not a number in [0, 1]"),
    (None, b'{"heard": [{"channel": "speech", "act": "Provide(YourTurn)", "confidence": NaN}]}', 400,
     "the confidence nan"),
    ({"act": "Move(NodYes)"}, None, 400, "is not allowed in form l01"),
    ({"act": "Dance()"}, None, 400, "unknown system act"),
    ({"heard": 5}, None, 422, "heard: a list of recognitions"),
    ({"heard": [], "loud": True}, None, 422, "loud: not a field of a turn"),
    ({"heard": [{"channel": "speech", "act": "Provide(YourTurn)", "confidence": 0.5, "x": 1}]}, None, 400,
     "a recognition has no field 'x'"),
    ({"heard": ["loud"]}, None, 400, "recognition 0: not a recognition"),
    ({"act": 7}, None, 422, "act: a system act's label"),
    ({"said": "Silence()"}, None, 400, "a list of user act labels"),
    (None, b"[1, 2]", 422, "a turn is an object"),
    ({"said": ["Nope()"]}, None, 400, "unknown user act 'Nope()'"),
    (None, b"not json", 422, "JSON"),
    (None, b"{" + b" " * 70_000 + b"}", 413, "the body is over 65536 bytes"),
])
def test_every_bad_request_is_a_4xx_that_changes_nothing(server, body, raw, status, message):
    server.request("POST", "/api/sessions", {})
    got, error = bad(server, "000001", body, raw)
    assert (got, message in error) == (status, True), error


def test_unknown_sessions_and_turns_after_the_end(server):
    assert server.request("POST", "/api/sessions/000042/turns", {})[0] == 404
    assert server.request("GET", "/api/sessions/000042")[0] == 404
    status, out = server.request("POST", "/api/sessions", {"max_turns": 1})
    status, out = server.request("POST", f"/api/sessions/{out['session']}/turns", {})
    assert out["step"]["done"] and out["step"]["truncated"]
    status, out = server.request("POST", "/api/sessions/000001/turns", {})
    assert status == 409 and "the dialogue is over" in out["error"]
    assert server.request("POST", "/api/sessions", {"channels": "smell"})[0] == 400
    assert server.request("POST", "/api/sessions", {"seed": -1})[0] == 422
    assert server.request("DELETE", "/api/sessions/000001")[0] == 204
    assert server.request("GET", "/api/sessions/000001")[0] == 404


def test_the_api_is_described_and_the_console_is_served(server):
    status, schema = server.request("GET", "/openapi.json")
    assert status == 200 and "/api/sessions/{name}/turns" in schema["paths"]
    status, page = server.request("GET", "/")
    assert status == 200 and "<title>rdsl console</title>" in page
    assert "http://" not in page.replace("http://www.w3.org", "") and "https://" not in page  # nothing from outside
    status, g = server.request("GET", "/api/game")
    assert g["game"] == "arm_imitation" and {c["name"] for c in g["channels"]} == {"speech", "gesture"}


def test_a_websocket_streams_turns_and_survives_a_bad_one(server):
    from websockets.sync.client import connect

    server.request("POST", "/api/sessions", {})
    with connect(server.url.replace("http", "ws") + "/api/sessions/000001/ws", open_timeout=TIMEOUT) as ws:
        ws.send(json.dumps({"heard": [{"channel": "radio", "act": "x", "confidence": 1}]}))
        out = json.loads(ws.recv(timeout=TIMEOUT))
        assert out["status"] == 400 and "unknown channel" in out["error"]
        ws.send(json.dumps({"heard": []}))
        out = json.loads(ws.recv(timeout=TIMEOUT))
        assert out["session"] == "000001" and out["step"]["turn"] == 1
    assert server.request("GET", "/api/sessions/000001")[1]["step"]["turn"] == 1


def test_a_token_guards_every_request(tmp_path):
    s = Server(str(ARM), "--token", "s3cret")
    try:
        assert s.request("GET", "/api/game")[0] == 401
        assert s.request("GET", "/api/game", headers={"Authorization": "Bearer wrong"})[0] == 401
        assert s.request("GET", "/api/game", headers={"Authorization": "Bearer s3cret"})[0] == 200
        assert s.request("GET", "/?token=s3cret")[0] == 200
        from websockets.exceptions import ConnectionClosed, InvalidStatus
        from websockets.sync.client import connect

        s.request("POST", "/api/sessions", {}, headers={"Authorization": "Bearer s3cret"})
        with pytest.raises((InvalidStatus, ConnectionClosed)):
            with connect(s.url.replace("http", "ws") + "/api/sessions/000001/ws", open_timeout=TIMEOUT) as ws:
                ws.send("{}")
                ws.recv(timeout=TIMEOUT)
    finally:
        s.stop()


def test_it_listens_elsewhere_only_with_a_token():
    r = subprocess.run([sys.executable, "-m", "rdsl.cli", "serve", str(ARM), "--host", "0.0.0.0", "--port", "0"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "refusing to listen on 0.0.0.0 without --token" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_killed_server_resumes_its_sessions_from_their_logs(tmp_path):
    logs = tmp_path / "logs"
    s = Server(str(ARM), "--log", str(logs))
    child, rng = Child(random.Random(3)), random.Random(4)
    try:
        s.request("POST", "/api/sessions", {"seed": 9})
        s.request("POST", "/api/sessions", {"seed": 10})
        step = s.request("GET", "/api/sessions/000001")[1]["step"]
        for _ in range(9):
            act = wizard(step["allowed"], rng)
            step = s.request("POST", "/api/sessions/000001/turns", {"heard": child.answer(act), "act": act})[1]["step"]
        s.kill()  # SIGKILL mid-dialogue
    finally:
        s.stop()
    with open(logs / "000001.jsonl", "ab") as f:
        f.write(b'{"record": "turn", "turn": 10, "st')  # a record the dying server never finished
    s = Server(str(ARM), "--log", str(logs))
    try:
        assert "2 session(s) resumed" in s.banner
        again = s.request("GET", "/api/sessions/000001")[1]["step"]
        assert again == step  # where it stood, proposal included
        for _ in range(200):
            if again["done"]:
                break
            act = wizard(again["allowed"], rng)
            again = s.request("POST", "/api/sessions/000001/turns", {"heard": child.answer(act), "act": act})[1]["step"]
        assert again["goal"]
        assert s.request("POST", "/api/sessions", {})[1]["session"] == "000003"
    finally:
        s.stop()
    log = L.read_log(logs / "000001.jsonl", game("arm"))
    assert [r["turn"] for r in log.turns] == list(range(1, len(log.turns) + 1)) and log.done  # none lost, none twice
    assert Session.resume(logs / "000001.jsonl", game("arm")).current().state == again["state"]


def test_many_sessions_at_once_keep_apart(server, tmp_path):
    """Ten clients at once, each a whole game: every log replays to its own session's end."""
    names = [server.request("POST", "/api/sessions", {"policy": False})[1]["session"] for _ in range(10)]
    with ThreadPoolExecutor(5) as pool:
        ends = list(pool.map(lambda nk: play_to_the_end(server, nk[0], nk[1]), zip(names, range(10))))
    for name, end in zip(names, ends):
        assert end["goal"]
        replayed = Session.resume(tmp_path / "logs" / f"{name}.jsonl", game("arm"))
        assert replayed.current().state == end["state"]
        replayed.close()


def test_simulated_dialogues_are_logged_in_the_same_format(tmp_path):
    """`rdsl simulate --json` prints the records `--log DIR` writes: the live sessions' format, with
    what the user said always known. The arm game's robot draws nothing, so a simulated log replays
    as a live session to the same states."""
    args = [sys.executable, "-m", "rdsl.cli", "simulate", str(ARM), "-n", "2", "--seed", "4"]
    printed = subprocess.run(args + ["--json"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert printed.returncode == 0, printed.stderr
    records = [json.loads(line) for line in printed.stdout.splitlines()]
    assert [r["record"] for r in records].count("dialogue") == 2
    subprocess.run(args + ["--log", str(tmp_path)], cwd=ROOT, check=True, capture_output=True, timeout=120)
    logs = [L.read_log(tmp_path / f"00000{k}.jsonl", game("arm")) for k in (1, 2)]
    assert [r for log in logs for r in (log.header, *log.turns)] == records
    for k, log in enumerate(logs):
        assert log.header["seed"] == 4 + k and not log.header["live"] and log.done
        assert all(isinstance(r["said"], list) for r in log.turns)
        assert sum(len(r["heard"]) for r in log.turns) > 0
        replayed = Session.resume(log.path, game("arm"))
        assert replayed.current().state == log.turns[-1]["next_state"]
        replayed.close()


# ---------------------------------------------------------------- what a review found (session 4)
@pytest.mark.parametrize("heard, said, message", [
    ([{"channel": "speech", "act": "Move", "args": 5, "confidence": 0.5}], None,
     "args is a list of the act's arguments"),
    ([{"channel": "speech", "act": "Move", "args": True, "confidence": 0.5}], None, "args is a list"),
    ([{"channel": "speech", "act": "Move", "args": "LeftArmUp", "confidence": 0.5}], None, "args is a list"),
    ([{"channel": "speech", "act": "Move", "args": [["LeftArmUp"]], "confidence": 0.5}], None, "args is a list"),
    ([], [{"x": 1}], "said 0: unknown user act"),
    ([], [["Silence()"]], "said 0: unknown user act"),
])
def test_odd_types_in_a_turn_are_4xx_not_500(server, heard, said, message):
    server.request("POST", "/api/sessions", {})
    status, error = bad(server, "000001", {"heard": heard, "said": said})
    assert status == 400 and message in error, error


def test_a_websocket_answers_binary_oversized_and_odd_messages_and_stays_open(server):
    from websockets.sync.client import connect

    server.request("POST", "/api/sessions", {})
    with connect(server.url.replace("http", "ws") + "/api/sessions/000001/ws", open_timeout=TIMEOUT,
                 max_size=None) as ws:
        for message, status in [(b"\x00\x01", 415), ("{" + " " * 70_000 + "}", 413),
                                (json.dumps({"heard": [{"channel": "speech", "act": "Move", "args": 5,
                                                        "confidence": 0.5}]}), 400),
                                (json.dumps({"said": [{"x": 1}]}), 400), ("[]", 422)]:
            ws.send(message)
            out = json.loads(ws.recv(timeout=TIMEOUT))
            assert out["status"] == status, out
        ws.send(json.dumps({"heard": []}))
        assert json.loads(ws.recv(timeout=TIMEOUT))["step"]["turn"] == 1


def test_other_sites_and_other_hosts_cannot_drive_a_tokenless_server(server):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    server.request("POST", "/api/sessions", {})
    turn = json.dumps({"heard": []}).encode()
    status, out = server.request("POST", "/api/sessions/000001/turns", raw=turn, headers={"Content-Type": "text/plain"})
    assert status == 415, out
    status, out = server.request("POST", "/api/sessions/000001/turns", raw=turn,
                                 headers={"Origin": "http://evil.example"})
    assert status == 403 and "another site" in out["error"]
    status, out = server.request("GET", "/api/sessions/000001/log", headers={"Host": "attacker.example:80"})
    assert status == 403 and "this machine only" in out["error"]
    with pytest.raises(InvalidStatus):
        with connect(server.url.replace("http", "ws") + "/api/sessions/000001/ws", open_timeout=TIMEOUT,
                     origin="http://evil.example"):
            pass
    assert server.request("GET", "/api/sessions/000001")[1]["step"]["turn"] == 0  # none of it took a turn
    own = server.url  # the console's own origin is welcome
    assert server.request("POST", "/api/sessions/000001/turns", {"heard": []}, headers={"Origin": own})[0] == 200


def test_a_turn_sent_again_after_a_lost_answer_is_not_taken_twice(server, tmp_path):
    server.request("POST", "/api/sessions", {})
    first = server.request("POST", "/api/sessions/000001/turns", {"heard": [], "turn": 1})[1]["step"]
    again = server.request("POST", "/api/sessions/000001/turns", {"heard": [], "turn": 1})[1]["step"]
    assert again == first and first["turn"] == 1
    status, out = server.request("POST", "/api/sessions/000001/turns", {"heard": [], "turn": 5})
    assert status == 409 and "is not the next turn (2)" in out["error"]
    assert len(L.read_log(tmp_path / "logs" / "000001.jsonl", game("arm")).turns) == 1


def test_closed_finished_and_broken_logs_are_not_resumed(tmp_path):
    logs = tmp_path / "logs"
    s = Server(str(ARM), "--log", str(logs))
    try:
        for _ in range(3):
            s.request("POST", "/api/sessions", {"max_turns": 2})
        s.request("POST", "/api/sessions/000002/turns", {})
        s.request("POST", "/api/sessions/000002/turns", {})  # finished (the turn limit)
        assert s.request("DELETE", "/api/sessions/000003")[0] == 204
        assert s.request("POST", "/api/sessions/000003/turns", {})[0] == 404
    finally:
        s.stop()
    (logs / "000009.jsonl").write_bytes(b"")  # a file some crash left empty
    unterminated = (logs / "000001.jsonl").read_bytes() + json.dumps({"record": "turn", "turn": 1}).encode()
    (logs / "000001.jsonl").write_bytes(unterminated)  # a whole record without its newline: never answered
    s = Server(str(ARM), "--log", str(logs))
    try:
        assert "1 session(s) resumed" in s.banner
        assert [x["session"] for x in s.request("GET", "/api/sessions")[1]] == ["000001"]
        assert s.request("GET", "/api/sessions/000001")[1]["step"]["turn"] == 0
        assert s.request("POST", "/api/sessions", {})[1]["session"] == "000010"  # after every log there
        s.request("POST", "/api/sessions/000001/turns", {})
    finally:
        s.stop()
    log = L.read_log(logs / "000001.jsonl", game("arm"))
    assert [r["turn"] for r in log.turns] == [1]  # the unterminated record dropped on disk too
    assert L.read_log(logs / "000003.jsonl").closed


def test_every_error_has_the_same_shape(server):
    status, out = server.request("GET", "/api/nothing-here")
    assert status == 404 and "error" in out
    status, out = server.request("PUT", "/api/sessions")
    assert status == 405 and "error" in out
    import http.client

    host, port = server.url.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=TIMEOUT)
    conn.putrequest("POST", "/api/sessions")
    conn.putheader("Content-Type", "application/json")
    conn.putheader("Transfer-Encoding", "chunked")
    conn.endheaders()
    chunk = b"{" + b" " * 124_000 + b"}"
    conn.send(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n0\r\n\r\n")
    r = conn.getresponse()
    assert r.status == 413 and "error" in json.loads(r.read())
    conn.close()


def test_the_api_docs_carry_the_token(tmp_path):
    s = Server(str(ARM), "--token", "t0k")
    try:
        status, page = s.request("GET", "/docs?token=t0k")
        assert status == 200 and "/openapi.json?token=t0k" in page
        assert s.request("GET", "/openapi.json?token=t0k")[0] == 200
    finally:
        s.stop()


def test_a_session_resumes_only_with_the_policy_that_played_it(tmp_path):
    for k in (1, 2):
        r = subprocess.run([sys.executable, "-m", "rdsl.cli", "train", str(ARM), "--dialogues", "200", "--seed", str(k),
                            "--out", str(tmp_path / f"p{k}")], cwd=ROOT, capture_output=True, timeout=120)
        assert r.returncode == 0, r.stderr
    policy = tmp_path / "policy.npz"
    policy.write_bytes((tmp_path / "p1" / "policy.npz").read_bytes())
    logs = tmp_path / "logs"
    s = Server(str(ARM), "--log", str(logs), "--policy", str(policy))
    try:
        s.request("POST", "/api/sessions", {})
        s.request("POST", "/api/sessions/000001/turns", {})
    finally:
        s.stop()
    policy.write_bytes((tmp_path / "p2" / "policy.npz").read_bytes())  # retrained, same name
    s = Server(str(ARM), "--log", str(logs), "--policy", str(policy))
    try:
        assert "resumed" not in s.banner and s.request("GET", "/api/sessions")[1] == []
    finally:
        s.stop()
