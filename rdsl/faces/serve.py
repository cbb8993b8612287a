"""`rdsl serve GAME`: live sessions over HTTP and WebSocket, a browser console, and logs.

Each session is an `rdsl.Session`. The API (docs/serve.md) is JSON under `/api`; the OpenAPI
schema is at `/docs`; the console is at `/`. Requests run on the server's one event loop, so
a session's turns never interleave; a turn is answered only once its log record is on disk.
Every bad request gets a 4xx with a message and leaves its session as it was.
"""


import asyncio
import hmac
import json
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rdsl.compiler.game import CompiledGame
from rdsl.runtime import dialogue_log as L
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.session import Session, SessionError, Step

BODY_LIMIT = 64 * 1024  # bytes: a turn with a thousand recognitions fits
MAX_SESSIONS = 10_000
LOCAL_HOSTS = {"127.0.0.1", "localhost", "::1"}
EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2


class ApiError(Exception):
    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


@dataclass
class Live:
    session: Session
    step: Step
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)


class Registry:
    """The server's sessions, by id ("000001", …), each with its last step and its log so far."""

    def __init__(self, game: CompiledGame, agent=None, policy_id: str | None = None, log_dir: Path | None = None,
                 seed: int = 0):
        self.game, self.agent, self.policy_id, self.log_dir, self.seed = game, agent, policy_id, log_dir, seed
        self.sessions: dict[str, Live] = {}
        self.count = 0

    def create(self, seed: int | None = None, channels: str | None = None, max_turns: int | None = None,
               use_policy: bool = True) -> tuple[str, Live]:
        if len(self.sessions) >= MAX_SESSIONS:
            raise ApiError(503, f"the server holds {MAX_SESSIONS} sessions; close some (DELETE) first")
        self.count += 1
        name = f"{self.count:06d}"
        agent = self.agent if use_policy else None
        log = self.log_dir / f"{name}.jsonl" if self.log_dir is not None else None
        try:
            session = Session(self.game, agent, channels=channels or "joint",
                              seed=self.seed + self.count if seed is None else seed, max_turns=max_turns,
                              log=log, name=name, policy_id=self.policy_id if agent is not None else None,
                              sync=False)
            step = session.start()
        except SessionError as e:
            self.count -= 1
            raise ApiError(400, str(e)) from None
        live = self.sessions[name] = Live(session, step)
        return name, live

    def get(self, name: str) -> Live:
        live = self.sessions.get(name)
        if live is None:
            raise ApiError(404, f"no session {name!r}")
        return live

    def resume(self) -> list[str]:
        """Every session whose log is in the log folder, replayed to where it stood."""
        if self.log_dir is None or not self.log_dir.is_dir():
            return []
        resumed = []
        for path in L.iter_logs(self.log_dir):
            log = L.read_log(path, self.game)
            used = log.header.get("policy")
            agent = self.agent if used is not None else None
            session = Session.resume(path, self.game, agent, self.policy_id if used is not None else None, sync=False)
            self.sessions[session.name] = Live(session, session.current())
            if session.name.isdigit():
                self.count = max(self.count, int(session.name))
            resumed.append(session.name)
        return resumed


def create_app(registry: Registry, token: str | None = None, console: bool = True):
    from fastapi import Body, FastAPI, Request, WebSocket, WebSocketDisconnect
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
    from pydantic import BaseModel, ConfigDict, Field

    class HeardIn(BaseModel):
        model_config = ConfigDict(extra="forbid")
        channel: str = Field(description="a channel of the game")
        act: str = Field(description="the user act recognised, as a label such as Answer(yes)")
        confidence: float = Field(description="the recogniser's confidence, in [0, 1]")
        args: list[Any] | None = Field(default=None, description="the act's arguments, when `act` is a name")
        position: int | None = Field(default=None, description="its place in the user's turn (default: per channel)")

    class TurnIn(BaseModel):
        model_config = ConfigDict(extra="forbid")
        heard: list[HeardIn] = Field(default_factory=list, description="what the recognisers reported; [] is silence")
        act: str | None = Field(default=None, description="the act the robot performed (default: the proposed one)")
        said: list[str] | None = Field(default=None, description="what the user did, when a person knows it")
        simulate: bool = Field(default=False, description="the game's channels hear `said`, as in simulation")

    class SessionIn(BaseModel):
        model_config = ConfigDict(extra="forbid")
        seed: int | None = Field(default=None, ge=0, le=2**63 - 1)
        channels: str | None = Field(default=None, description="joint, or channel names separated by commas")
        max_turns: int | None = Field(default=None, ge=1, le=100_000)
        policy: bool = Field(default=True, description="false: the robot proposes acts at random (a wizard's session)")

    app = FastAPI(title=f"rdsl serve: {registry.game.name}", version=str(L.VERSION),
                  description="Live dialogues of a compiled rdsl game (docs/serve.md).")

    def authorised(headers, query) -> bool:
        if token is None:
            return True
        given = headers.get("authorization", "")
        given = given[7:] if given.lower().startswith("bearer ") else query.get("token", "")
        return hmac.compare_digest(given.encode(), token.encode())

    app.add_middleware(Guard, authorised=authorised)

    @app.exception_handler(ApiError)
    async def api_error(request, e: ApiError):
        return JSONResponse({"error": str(e)}, status_code=e.status)

    @app.exception_handler(RequestValidationError)
    async def invalid(request, e: RequestValidationError):
        first = e.errors()[0] if e.errors() else {}
        if first.get("type") == "json_invalid":
            return JSONResponse({"error": "the body is not valid JSON"}, status_code=422)
        where = ".".join(str(x) for x in first.get("loc", ()) if x != "body")
        return JSONResponse({"error": f"{where}: {first.get('msg', 'invalid')}" if where else first.get("msg", "invalid"),
                             "details": json.loads(json.dumps(e.errors(), default=str))}, status_code=422)

    def reply(content: dict, status: int = 200):
        # the step is plain JSON already: FastAPI's encoder would walk it again, at a cost per turn
        return Response(json.dumps(content), status_code=status, media_type="application/json")

    async def play(live: Live, turn: dict) -> dict:
        """One turn, answered once its log record is on disk (fsynced in a thread: other sessions go on)."""
        session = live.session
        try:
            step = session.turn(turn.get("heard", []), act=turn.get("act"), said=turn.get("said"),
                                simulate=turn.get("simulate", False))
        except SessionError as e:
            raise ApiError(409 if "is over" in str(e) else 400, str(e)) from None
        except GameRuntimeError as e:
            raise ApiError(409, f"the game did something impossible at run time: {e}") from None
        live.step = step
        await asyncio.to_thread(session.sync_log)
        return step.to_json()

    @app.get("/api/game")
    async def describe() -> dict:
        return describe_game(registry)

    @app.post("/api/sessions", status_code=201)
    async def new_session(body: SessionIn = Body(default_factory=SessionIn)):
        name, live = registry.create(body.seed, body.channels, body.max_turns, body.policy)
        return reply({"session": name, "step": live.step.to_json()}, 201)

    @app.get("/api/sessions")
    async def list_sessions() -> list[dict]:
        return [{"session": n, "turn": x.step.turn, "done": x.step.done} for n, x in registry.sessions.items()]

    @app.get("/api/sessions/{name}")
    async def get_session(name: str):
        return reply({"session": name, "step": registry.get(name).step.to_json()})

    # The body is read here, not by FastAPI's model: `Session.turn` checks every field of a turn, and
    # validating twice costs more than the turn. The schema in /docs is still TurnIn's.
    @app.post("/api/sessions/{name}/turns", openapi_extra={"requestBody": {
        "required": True, "content": {"application/json": {"schema": TurnIn.model_json_schema()}}}})
    async def take_turn(name: str, request: Request):
        live = registry.get(name)
        turn = parse_turn(await request.body())
        async with live.lock:
            return reply({"session": name, "step": await play(live, turn)})

    @app.get("/api/sessions/{name}/log")
    async def get_log(name: str):
        lines = "".join(json.dumps(r, sort_keys=True) + "\n" for r in registry.get(name).session.records)
        return PlainTextResponse(lines, media_type="application/x-ndjson")

    @app.delete("/api/sessions/{name}", status_code=204)
    async def close_session(name: str):
        registry.get(name).session.close()
        del registry.sessions[name]

    @app.websocket("/api/sessions/{name}/ws")
    async def stream(ws: WebSocket, name: str):
        if not authorised(ws.headers, ws.query_params):
            await ws.close(code=1008)
            return
        await ws.accept()
        try:
            while True:
                text = await ws.receive_text()
                try:
                    if len(text) > BODY_LIMIT:
                        raise ApiError(413, f"the message is over {BODY_LIMIT} bytes")
                    live = registry.get(name)
                    turn = parse_turn(text.encode())
                    async with live.lock:
                        out = {"session": name, "step": await play(live, turn)}
                except ApiError as e:
                    out = {"error": str(e), "status": e.status}
                await ws.send_text(json.dumps(out))
        except WebSocketDisconnect:
            return

    if console:
        @app.get("/", response_class=HTMLResponse)
        async def page() -> str:
            return console_html()

    return app


TURN_FIELDS = ("heard", "act", "said", "simulate")


def parse_turn(data: bytes) -> dict:
    """A turn's body as a dict of its fields; what is in them, `Session.turn` checks."""
    try:
        turn = json.loads(data) if data.strip() else {}
    except (ValueError, UnicodeDecodeError):
        raise ApiError(422, "the body is not valid JSON") from None
    if not isinstance(turn, dict):
        raise ApiError(422, f"a turn is an object with the fields {', '.join(TURN_FIELDS)}")
    extra = sorted(set(turn) - set(TURN_FIELDS))
    if extra:
        raise ApiError(422, f"{extra[0]}: not a field of a turn ({', '.join(TURN_FIELDS)})")
    if not isinstance(turn.get("heard", []), list):
        raise ApiError(422, "heard: a list of recognitions")
    if not isinstance(turn.get("simulate", False), bool):
        raise ApiError(422, "simulate: true or false")
    act = turn.get("act")
    if act is not None and not isinstance(act, str):
        raise ApiError(422, "act: a system act's label")
    return turn


class Guard:
    """Every HTTP request: the token, and a body of at most BODY_LIMIT bytes, as declared and as read.
    (Plain ASGI: Starlette's BaseHTTPMiddleware costs more per request than a turn does.)"""

    def __init__(self, app, authorised):
        self.app, self.authorised = app, authorised

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        from starlette.datastructures import Headers, QueryParams

        headers = Headers(scope=scope)
        if not self.authorised(headers, QueryParams(scope.get("query_string", b""))):
            return await _refuse(send, 401, "a bearer token is required (Authorization: Bearer …)")
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > BODY_LIMIT):
            return await _refuse(send, 413, f"the body is over {BODY_LIMIT} bytes")
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > BODY_LIMIT:
                raise _TooLarge
            return message

        started = False

        async def watch(message):
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited, watch)
        except _TooLarge:
            if not started:
                await _refuse(send, 413, f"the body is over {BODY_LIMIT} bytes")


class _TooLarge(Exception):
    pass


async def _refuse(send, status: int, message: str) -> None:
    body = json.dumps({"error": message}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def describe_game(registry: Registry) -> dict:
    m = registry.game.model
    return {
        "game": m.name, "title": m.title, "source_hash": registry.game.source_hash,
        "policy": registry.policy_id, "log_version": L.VERSION,
        "system_acts": [{"label": a.label, "name": a.name, "args": list(a.args)} for a in m.system_acts],
        "user_acts": [{"label": a.label, "name": a.name, "args": list(a.args), "template": a.template}
                      for a in m.user_acts],
        "channels": [{"name": c.name, "carries": [m.user_acts[u].label for u in c.carries]} for c in m.channels],
        "forms": [f.name for f in m.forms],
        "beliefs": [{"name": b.name, "slots": b.slots} for b in m.beliefs],
    }


def console_html() -> str:
    from importlib.resources import files

    return files("rdsl").joinpath("templates/console.html").read_text(encoding="utf-8")


# ------------------------------------------------------------ the command
def run(args) -> int:
    host, token = args.host, args.token
    if host not in LOCAL_HOSTS and not token:
        print(f"rdsl serve: refusing to listen on {host} without --token: anyone who can reach it could drive "
              "the robot (give --token T, or keep the default --host 127.0.0.1)", file=sys.stderr)
        return EXIT_USAGE
    try:
        import uvicorn  # noqa: F401
        import fastapi  # noqa: F401
    except ImportError as e:
        print(f"rdsl serve needs FastAPI and uvicorn ({e.name} is missing): pip install 'rdsl[serve]'", file=sys.stderr)
        return EXIT_ERROR
    from rdsl.faces.play import _compile
    from rdsl.runtime.train import PolicyError, load_policy

    game = _compile(args.file)
    if game is None:
        return EXIT_ERROR
    agent = policy_id = None
    if args.policy:
        try:
            agent, _ = load_policy(Path(args.policy), game)
        except PolicyError as e:
            print(f"rdsl: {e}", file=sys.stderr)
            return EXIT_ERROR
        policy_id = Path(args.policy).name
    registry = Registry(game, agent, policy_id, Path(args.log) if args.log else None, args.seed or 0)
    try:
        resumed = registry.resume()
    except L.LogError as e:
        print(f"rdsl serve: --log: {e}", file=sys.stderr)
        return EXIT_ERROR
    return serve(create_app(registry, token), host, args.port, registry, resumed)


def serve(app, host: str, port: int, registry: Registry, resumed: list[str]) -> int:
    import uvicorn

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    # answers go out as soon as they are written (accepted sockets inherit it on Linux): without it,
    # a response written in two parts waits for the client's delayed ACK, some 40 ms
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        print(f"rdsl serve: cannot listen on {host}:{port}: {e.strerror}", file=sys.stderr)
        return EXIT_ERROR
    sock.listen(2048)  # connections made before the server runs wait in the backlog
    bound = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    notes = [f"game {registry.game.name}", f"policy {registry.policy_id or 'none (random proposals)'}"]
    if registry.log_dir is not None:
        notes.append(f"log {registry.log_dir}" + (f", {len(resumed)} session(s) resumed" if resumed else ""))
    print(f"rdsl serve: http://{shown}:{bound}/ ({'; '.join(notes)})", flush=True)
    config = uvicorn.Config(app, log_level="warning", access_log=False, ws_max_size=BODY_LIMIT)
    uvicorn.Server(config).run(sockets=[sock])
    for live in registry.sessions.values():
        live.session.close()
    return EXIT_OK
