"""`rdsl serve GAME`: live sessions over HTTP and WebSocket, a browser console, and logs.

Each session is an `rdsl.Session`. The API (docs/serve.md) is JSON under `/api`; the OpenAPI
schema is at `/docs`; the console is at `/`. Requests run on the server's one event loop, so
a session's turns never interleave; a turn is answered only once its log record is on disk.
Every bad request gets a 4xx with a message and leaves its session as it was.
"""


import asyncio
import gc
import hashlib
import hmac
import json
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

from rdsl.compiler.game import CompiledGame
from rdsl.errors import RdslUserError
from rdsl.runtime import dialogue_log as L
from rdsl.runtime.evaluate import GameRuntimeError
from rdsl.runtime.session import Session, SessionError, Step

BODY_LIMIT = 64 * 1024  # bytes: a turn with a thousand recognitions fits
MAX_SESSIONS = 10_000
LOCAL_HOSTS = {"127.0.0.1", "localhost", "::1"}
EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2


class ApiError(RdslUserError):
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
        self.skipped: list[str] = []  # logs a restart did not resume, and why

    def create(self, seed: int | None = None, channels: str | None = None, max_turns: int | None = None,
               use_policy: bool = True) -> tuple[str, Live]:
        open_now = sum(not x.session.done for x in self.sessions.values())
        if open_now >= MAX_SESSIONS:
            raise ApiError(503, f"the server holds {MAX_SESSIONS} open sessions; close some (DELETE) first")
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
            raise ApiError(400, str(e)) from None
        live = self.sessions[name] = Live(session, step)
        return name, live

    def get(self, name: str) -> Live:
        live = self.sessions.get(name)
        if live is None:
            raise ApiError(404, f"no session {name!r}")
        return live

    def resume(self) -> list[str]:
        """The open sessions whose logs are in the log folder, replayed to where they stood. Finished
        and closed sessions stay on disk only; a log that cannot be replayed is skipped and named."""
        if self.log_dir is None or not self.log_dir.is_dir():
            return []
        resumed = []
        for path in L.iter_logs(self.log_dir):
            if path.stem.isdigit():  # new sessions are numbered after every log there, resumed or not
                self.count = max(self.count, int(path.stem))
            try:
                log = L.read_log(path, self.game)
                if log.done or log.closed:
                    continue
                used = log.header.get("policy")
                if used is not None and used != self.policy_id:
                    raise L.LogError(f"{path}:1: played with policy {used!r}; this server has "
                                     f"{self.policy_id or 'none'}")
                agent = self.agent if used is not None else None
                session = Session.resume(path, self.game, agent, used, sync=False)
            except L.LogError as e:
                self.skipped.append(str(e))
                continue
            self.sessions[session.name] = Live(session, session.current())
            resumed.append(session.name)
        return resumed


def create_app(registry: Registry, token: str | None = None, console: bool = True):
    from fastapi import FastAPI, Request, WebSocket
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
    from pydantic import BaseModel, ConfigDict, Field
    from starlette.exceptions import HTTPException as StarletteHTTPException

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
        turn: int | None = Field(default=None,
                                 description="the number this turn will have (the step's turn + 1): sent again after "
                                             "a lost answer, it is answered with the step it took, not taken twice")

    class SessionIn(BaseModel):
        model_config = ConfigDict(extra="forbid")
        seed: int | None = Field(default=None, ge=0, le=2**63 - 1)
        channels: str | None = Field(default=None, description="joint, or channel names separated by commas")
        max_turns: int | None = Field(default=None, ge=1, le=100_000)
        policy: bool = Field(default=True, description="false: the robot proposes acts at random (a wizard's session)")

    app = FastAPI(title=f"rdsl serve: {registry.game.name}", version=str(L.VERSION), docs_url=None,
                  description="Live dialogues of a compiled rdsl game (docs/serve.md).")

    app.add_middleware(Guard, token=token)

    @app.exception_handler(ApiError)
    async def api_error(request, e: ApiError):
        return JSONResponse({"error": str(e)}, status_code=e.status)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request, e: StarletteHTTPException):  # unknown routes, wrong methods: the same shape
        return JSONResponse({"error": str(e.detail)}, status_code=e.status_code)

    @app.exception_handler(RequestValidationError)
    async def invalid(request, e: RequestValidationError):
        first = e.errors()[0] if e.errors() else {}
        if first.get("type") == "json_invalid":
            return JSONResponse({"error": "the body is not valid JSON"}, status_code=422)
        where = ".".join(str(x) for x in first.get("loc", ()) if x != "body")
        msg = first.get("msg", "invalid")
        return JSONResponse({"error": f"{where}: {msg}" if where else msg,
                             "details": json.loads(json.dumps(e.errors(), default=str))}, status_code=422)

    def reply(content: dict, status: int = 200):
        # the step is plain JSON already: FastAPI's encoder would walk it again, at a cost per turn
        return Response(json.dumps(content), status_code=status, media_type="application/json")

    async def play(live: Live, turn: dict) -> dict:
        """One turn, answered once its log record is on disk (fsynced in a thread: other sessions go on).
        The caller holds the session's lock."""
        session = live.session
        if session.closed:
            raise ApiError(404, f"no session {session.name!r} (it was closed)")
        number = turn.get("turn")
        if number is not None:
            now = live.step.turn
            if number == now and now > 0:  # the answer to this turn was lost: the same answer again
                return live.step.to_json()
            if number != now + 1:
                raise ApiError(409, f"turn {number} is not the next turn ({now + 1})")
        try:
            step = session.turn(turn.get("heard", []), act=turn.get("act"), said=turn.get("said"),
                                simulate=turn.get("simulate", False))
        except SessionError as e:
            raise ApiError(409 if "is over" in str(e) else 400, str(e)) from None
        except GameRuntimeError as e:
            where = f" (at {e.span}, turn {e.turn})" if e.span is not None else ""
            raise ApiError(409, f"the game did something impossible at run time: {e}{where}") from None
        live.step = step
        await asyncio.to_thread(session.sync_log)
        return step.to_json()

    @app.get("/api/game")
    async def describe() -> dict:
        return describe_game(registry)

    @app.post("/api/sessions", status_code=201, openapi_extra={"requestBody": {
        "content": {"application/json": {"schema": SessionIn.model_json_schema()}}}})
    async def new_session(request: Request):
        data = await request.body()
        try:
            body = SessionIn.model_validate_json(data) if data.strip() else SessionIn()
        except ValueError as e:
            errors: list[dict[str, Any]] = getattr(e, "errors", lambda: [])()  # pydantic's ValidationError
            first = errors[0] if errors else {}
            if first.get("type") == "json_invalid":
                raise ApiError(422, "the body is not valid JSON") from None
            where = ".".join(str(x) for x in first.get("loc", ()))
            raise ApiError(422, f"{where}: {first.get('msg', 'invalid')}" if where else str(e)) from None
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
        live = registry.get(name)
        async with live.lock:  # after any turn in flight: it is answered and logged first
            live.session.close(record=True)
            registry.sessions.pop(name, None)

    @app.get("/docs", include_in_schema=False)
    async def api_docs(request: Request):
        from fastapi.openapi.docs import get_swagger_ui_html

        given = request.query_params.get("token")  # the Guard has checked it: pass it on to the schema
        url = "/openapi.json" + (f"?token={quote(given)}" if given else "")
        return get_swagger_ui_html(openapi_url=url, title=app.title)

    @app.websocket("/api/sessions/{name}/ws")
    async def stream(ws: WebSocket, name: str):
        refusal = refused(ws.headers, ws.query_params, token, websocket=True)
        if refusal is not None:
            await ws.close(code=1008, reason=refusal[1])
            return
        await ws.accept()
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            text = message.get("text")
            out: dict[str, Any]
            try:
                if text is None:
                    raise ApiError(415, "a turn is a JSON text message, not binary")
                data = text.encode("utf-8")
                if len(data) > BODY_LIMIT:
                    raise ApiError(413, f"the message is over {BODY_LIMIT} bytes")
                live = registry.get(name)
                turn = parse_turn(data)
                async with live.lock:
                    out = {"session": name, "step": await play(live, turn)}
            except ApiError as e:
                out = {"error": str(e), "status": e.status}
            except Exception as e:  # a bug of ours: say so, keep the connection, and log it where we can see it
                print(f"rdsl serve: internal error on a WebSocket turn: {type(e).__name__}: {e}", file=sys.stderr)
                out = {"error": "internal error (the server's log says more)", "status": 500}
            await ws.send_text(json.dumps(out))

    if console:
        @app.get("/", response_class=HTMLResponse)
        async def page() -> str:
            return console_html()

    return app


TURN_FIELDS = ("heard", "act", "said", "simulate", "turn")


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
    number = turn.get("turn")
    if number is not None and (isinstance(number, bool) or not isinstance(number, int)):
        raise ApiError(422, "turn: the number of the turn being taken")
    return turn


def _hostname(host: str) -> str:
    """'127.0.0.1:8765' -> '127.0.0.1', '[::1]:8765' -> '::1'."""
    if host.startswith("["):
        return host[1:].split("]", 1)[0]
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def refused(headers, query, token: str | None, *, websocket: bool = False, method: str = "GET"):
    """Why a request is refused, as (status, message), or None. Without a token the server is for this
    machine only, and a web page elsewhere must not drive it through the user's browser: the Host must
    be a local name (against DNS rebinding) and an Origin, when a browser sends one, this server's own
    (against cross-site requests). With a token, the token decides."""
    if token is not None:
        given = headers.get("authorization", "")
        given = given[7:] if given.lower().startswith("bearer ") else query.get("token", "")
        if not hmac.compare_digest(given.encode(), token.encode()):
            return 401, "a bearer token is required (Authorization: Bearer …)"
        return None
    host = headers.get("host", "")
    if _hostname(host) not in LOCAL_HOSTS:
        return 403, f"this server answers requests for this machine only, not for host {host!r:.60}"
    origin = headers.get("origin")
    if origin is not None and (websocket or method not in ("GET", "HEAD")):
        if origin.split("://", 1)[-1] != host:
            return 403, f"a request from another site ({origin!r:.60}) is refused"
    return None


class Guard:
    """Every HTTP request: the token, and a body of at most BODY_LIMIT bytes, as declared and as read.
    (Plain ASGI: Starlette's BaseHTTPMiddleware costs more per request than a turn does.)"""

    def __init__(self, app, token: str | None = None):
        self.app, self.token = app, token

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        from starlette.datastructures import Headers, QueryParams

        headers = Headers(scope=scope)
        refusal = refused(headers, QueryParams(scope.get("query_string", b"")), self.token, method=scope["method"])
        if refusal is not None:
            return await _refuse(send, *refusal)
        if scope["method"] == "POST" and not headers.get("content-type", "").startswith("application/json"):
            # a browser sends text/plain across sites without asking first: JSON it must ask for
            return await _refuse(send, 415, "a request body is JSON (Content-Type: application/json)")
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
        import fastapi  # noqa: F401 (only whether they import)
        import uvicorn  # noqa: F401
    except ImportError as e:
        print(f"rdsl serve needs FastAPI and uvicorn ({e.name} is missing): pip install 'rdsl[serve]'", file=sys.stderr)
        return EXIT_ERROR
    from rdsl.faces.play import _compile, _NoPolicy, load_policy_or_say

    game = _compile(args.file, args.import_path)
    if game is None:
        return EXIT_ERROR
    from rdsl.runtime.command import hierarchy_refusal

    refused = hierarchy_refusal(game, "rdsl serve")
    if refused:
        print(f"rdsl: {refused}", file=sys.stderr)
        return EXIT_USAGE
    try:
        agent = load_policy_or_say(args.policy, game)
    except _NoPolicy:
        return EXIT_ERROR
    policy_id = None
    if agent is not None:
        # the file's name and a hash of its bytes: a restarted server resumes a session only with the
        # very policy that proposed its acts
        digest = hashlib.sha256(Path(args.policy).read_bytes()).hexdigest()[:16]
        policy_id = f"{Path(args.policy).name}@{digest}"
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
    for why in registry.skipped:
        print(f"rdsl serve: not resumed: {why}", file=sys.stderr, flush=True)
    # frames up to 16 × the limit reach the handler, which answers those over it with a 413 message;
    # beyond that uvicorn closes the connection (1009), as it must stop reading somewhere
    config = uvicorn.Config(app, log_level="warning", access_log=False, ws_max_size=16 * BODY_LIMIT)
    # the game, its program and the sessions resumed are there for good: kept out of the collector's
    # full passes, which would otherwise walk them all, a few ms at a time, in the middle of turns
    gc.collect()
    gc.freeze()
    uvicorn.Server(config).run(sockets=[sock])
    for live in registry.sessions.values():
        live.session.close()
    return EXIT_OK
