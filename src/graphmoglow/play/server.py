"""`graphmoglow play`: a local web server and one page to steer the character live.

Where it sits: the front of `graphmoglow.play`.  `PlayConfig` + `serve` are the job,
``graphmoglow play`` is a thin front on them (`add_play_arguments` / `play_command`).  It
loads the shipped models (`graphmoglow.checkpoint`), gives every WebSocket client its own
`session.Session` (an `engine.LiveGenerator` on its own worker thread, the client's stream
and messages), which answers uploads with `fillview.view`.  One port serves everything,
through the `websockets` library:

* ``GET /`` the page, ``GET /static/...`` its script, style and the bundled three.js
  (copied into ``static/vendor/`` by ``./setup.sh`` from the npm package: no CDN, the page
  works offline);
* ``GET /stats`` JSON: the server's uptime, its clients and each client's measured frame
  rate (``fps``: frames sent in the last `FPS_WINDOW_S` seconds);
* ``/ws`` the WebSocket: JSON text messages both ways (the protocol below), binary
  messages for file uploads and downloads.

Pacing: each client's stream generates frames on its worker thread (batch 1, torch on one
intra-op thread, inference mode), at most `LEAD_FRAMES` ahead, and sends each at its
deadline (``1 / fps`` apart, the model's data rate, 20 fps): the next frames are generated
while the page draws this one, so a slow step on a busy machine does not delay a frame.  A
stream that falls more than `CATCH_UP_S` behind (a stalled machine) restarts its clock
instead of bursting.

Client -> server (``type`` field): ``control`` {forward, sideways, turn in [-1, 1], run},
``settings`` {model, temperature, lose}, ``reset``, ``pause`` {on}, ``record`` {on},
``download`` {format: npz | bvh}, ``open`` {name, size, mask?, gaps?, index?} followed by
one binary message with the file, ``view`` {index}.  Server -> client: ``hello`` (models,
skeleton, fps, limits), ``frame`` {i, model, joints: world cm (x, y, z per joint, flat),
root: [x cm, z cm, theta rad], contacts: per heel, control, hidden: joints lost, recording,
gen_ms, sent_ms}, ``status``, ``ready`` (send the announced file), ``fill``
(`fillview.view`), ``file`` (followed by one binary message), ``error`` {message}.  A malformed message, an out-of-range control or
an oversized file gets an ``error`` message and the connection stays open (a binary message
beyond the upload limit plus `TEXT_LIMIT` is refused by the protocol layer, which closes
that one connection with code 1009).  A client that disconnects frees its generator and
thread; clients beyond ``max_clients`` get an error and close code 1013.  The server listens
on 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import mimetypes
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import GraphMoGlowError
from .engine import LOSE_SETTINGS, LiveGenerator, SteerLimits
# The per-client half (re-exported: these names are importable from here, as before).
from .session import (CATCH_UP_S, FPS_WINDOW_S, LEAD_FRAMES, MESSAGE_TYPES, TEXT_LIMIT, UPLOAD_SUFFIXES,  # noqa: F401
                      ClientError, Session, parse_message)

STATIC = Path(__file__).resolve().parent / "static"
#: Files the page needs from npm (`./setup.sh` copies them here).
VENDOR_FILES = ("vendor/three.module.js", "vendor/three.core.js")

_CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                  ".css": "text/css; charset=utf-8", ".png": "image/png", ".json": "application/json",
                  ".txt": "text/plain; charset=utf-8", ".svg": "image/svg+xml"}


@dataclass
class PlayConfig:
    """Everything ``graphmoglow play`` does, as one value; `serve` runs it.

    Arguments:
        checkpoint: the model the page starts with (a path or a shipped name).
        compare: a second model the page's model switch offers ("none": only one).
        host: address to listen on (127.0.0.1: this machine only).
        port: TCP port (0: any free one; the URL is printed).
        no_browser: do not open the page in a browser.
        max_clients: simultaneous WebSocket clients; more are refused.
        fps: frames per second streamed (None: the model's data rate, 20).
        max_upload_mb: largest file a client may upload (MiB).
        temperature: a new client's latent standard deviation.
        seed: seeds every client's latent draws.
    """

    checkpoint: str = "stmg-bandai2"
    compare: str = "mg-bandai2"
    host: str = "127.0.0.1"
    port: int = 8000
    no_browser: bool = False
    max_clients: int = 4
    fps: float | None = None
    max_upload_mb: float = 32.0
    temperature: float = 1.0
    seed: int = 0

    def check(self) -> None:
        """One-line errors for values that cannot work."""
        if not 0 <= self.port <= 65535:
            raise GraphMoGlowError(f"--port {self.port}: must be 0..65535")
        if self.max_clients < 1:
            raise GraphMoGlowError("--max-clients must be >= 1")
        if self.fps is not None and not (math.isfinite(self.fps) and 1 <= self.fps <= 120):
            raise GraphMoGlowError(f"--fps {self.fps:g}: must be 1..120")
        if not (math.isfinite(self.temperature) and 0 <= self.temperature <= 2):
            raise GraphMoGlowError(f"--temperature {self.temperature:g}: must be in [0, 2]")
        if not (math.isfinite(self.max_upload_mb) and 0 < self.max_upload_mb <= 1024):
            raise GraphMoGlowError(f"--max-upload-mb {self.max_upload_mb:g}: must be in (0, 1024]")

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 2**20)


@dataclass
class ModelEntry:
    """A loaded model the page can switch to."""

    key: str
    label: str
    checkpoint: str
    model: Any
    skeleton: Any
    fps: float
    step: int | None = None


def load_models(cfg: PlayConfig) -> list[ModelEntry]:
    """The models of `cfg` (the default first), in eval mode, each run once so that lazily
    built caches exist before two threads use them."""
    import numpy as np

    from ..checkpoint import load_checkpoint
    from ..io.sequence import FALLBACK_FPS
    from ..skeleton import Skeleton

    names = [cfg.checkpoint] + ([cfg.compare] if cfg.compare and cfg.compare.lower() != "none" else [])
    entries: list[ModelEntry] = []
    for name in names:
        model, info = load_checkpoint(name)
        skeleton = Skeleton.from_dict(info["skeleton"])
        if entries and skeleton.n_joints != entries[0].skeleton.n_joints:
            raise GraphMoGlowError(f"{name}: {skeleton.n_joints} joints; {entries[0].checkpoint} has "
                                   f"{entries[0].skeleton.n_joints} (the page's models must share a skeleton)")
        kind = str(info["model_config"].get("model", "model"))
        key = kind
        while key in {e.key for e in entries}:
            key += "+"
        fps = float((info.get("data") or {}).get("fps", FALLBACK_FPS))
        entry = ModelEntry(key, key.upper(), str(name), model, skeleton, fps, info.get("step"))
        warm = LiveGenerator(model, skeleton, fps, key)
        warm.step()
        entries.append(entry)
        if not np.isfinite(warm.history).all():
            raise GraphMoGlowError(f"{name}: the model's first frame is not finite")
    return entries


def vendor_missing() -> list[str]:
    return [f for f in VENDOR_FILES if not (STATIC / f).is_file()]



class PlayServer:
    """The server of `cfg`: `start` it in a running event loop, `close` it when done."""

    def __init__(self, cfg: PlayConfig, models: list[ModelEntry] | None = None, log: Any = None):
        cfg.check()
        self.cfg = cfg
        self.log = log or (lambda text: print(f"graphmoglow play: {text}", flush=True))
        self.models = models or []
        self.sessions: dict[int, Session] = {}
        self.refused = 0
        self._next_id = 1
        self._server: Any = None
        self._threads: int | None = None
        self.started = time.monotonic()
        self.limits = SteerLimits()

    @property
    def fps(self) -> float:
        return float(self.cfg.fps or self.models[0].fps)

    @property
    def port(self) -> int:
        return int(self._server.sockets[0].getsockname()[1])

    @property
    def url(self) -> str:
        host = self.cfg.host if self.cfg.host not in ("0.0.0.0", "::", "") else "127.0.0.1"
        return f"http://{host}:{self.port}/"

    async def start(self) -> None:
        """Load the models (unless given), then listen."""
        import torch
        from websockets.asyncio.server import serve

        missing = vendor_missing()
        if missing:
            raise GraphMoGlowError(f"the page's three.js is not built ({', '.join(missing)} missing under {STATIC}): "
                                   "run ./setup.sh (it needs npm)")
        # One intra-op thread: each client generates on its own worker thread instead.
        self._threads = torch.get_num_threads()
        torch.set_num_threads(1)
        if not self.models:
            self.models = await asyncio.to_thread(load_models, self.cfg)
        self.started = time.monotonic()
        try:
            self._server = await serve(self.handler, self.cfg.host, self.cfg.port, process_request=self.http,
                                       max_size=self.cfg.max_upload_bytes + TEXT_LIMIT, compression=None,
                                       ping_interval=20, ping_timeout=20)
        except OSError as e:
            raise GraphMoGlowError(f"cannot listen on {self.cfg.host}:{self.cfg.port}: {e.strerror or e}") from None

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        for s in list(self.sessions.values()):
            s.close()
        self.sessions.clear()
        if self._threads is not None:
            import torch

            torch.set_num_threads(self._threads)

    def stats(self) -> dict:
        return {"uptime_s": round(time.monotonic() - self.started, 1), "target_fps": self.fps,
                "clients": [s.stats() for s in self.sessions.values()], "max_clients": self.cfg.max_clients,
                "refused": self.refused, "models": [e.key for e in self.models]}

    # --- HTTP ---------------------------------------------------------------------------

    def http(self, connection: Any, request: Any) -> Any:
        """Plain HTTP requests (everything but ``/ws``): the page, its files, ``/stats``."""
        path = request.path.split("?", 1)[0]
        if path == "/ws":
            return None  # the WebSocket handshake goes on
        if path == "/stats":
            return _response(200, json.dumps(self.stats()).encode(), _CONTENT_TYPES[".json"])
        if path in ("/", "/index.html"):
            return self._file(STATIC / "index.html")
        if path.startswith("/static/"):
            target = (STATIC / path[len("/static/"):]).resolve()
            if STATIC in target.parents and target.is_file():
                return self._file(target)
        return _response(404, f"not found: {path}\n".encode(), _CONTENT_TYPES[".txt"])

    def _file(self, path: Path) -> Any:
        kind = _CONTENT_TYPES.get(path.suffix.lower()) or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        return _response(200, path.read_bytes(), kind)

    # --- WebSocket ----------------------------------------------------------------------

    async def handler(self, ws: Any) -> None:
        if len(self.sessions) >= self.cfg.max_clients:
            self.refused += 1
            await ws.send(json.dumps({"type": "error", "message": f"server full: {self.cfg.max_clients} clients "
                                                                  "already connected (--max-clients)"}))
            await ws.close(1013, "server full")
            return
        ident = self._next_id
        self._next_id += 1
        session = Session(self, ident, ws)
        self.sessions[ident] = session
        self.log(f"client {ident} connected ({len(self.sessions)} of {self.cfg.max_clients})")
        try:
            await ws.send(json.dumps(self.hello(session)))
            session.task = asyncio.create_task(self._stream(session))
            async for message in ws:
                try:
                    if isinstance(message, bytes):
                        await session.handle_binary(message)
                    else:
                        await session.handle_text(message)
                except GraphMoGlowError as e:
                    await ws.send(json.dumps({"type": "error", "message": str(e)}))
                except Exception as e:  # a bug must not take the server down; the client learns of it
                    self.log(f"client {ident}: internal error: {type(e).__name__}: {e}")
                    await ws.send(json.dumps({"type": "error", "message": f"internal error: {type(e).__name__}: {e}"}))
        except Exception:
            pass  # the connection broke (closed, message too big); its session ends below
        finally:
            fps = session.fps()
            session.close()
            self.sessions.pop(ident, None)
            self.log(f"client {ident} left after {time.monotonic() - session.connected:.1f} s, "
                     f"{session.frames} frames (last {FPS_WINDOW_S:g} s: {fps:.1f} fps)")

    async def _stream(self, session: Session) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            await session.stream()
        except (ConnectionClosed, asyncio.CancelledError):
            pass
        except Exception as e:
            self.log(f"client {session.id}: stream stopped: {type(e).__name__}: {e}")
            try:
                await session.send(type="error", message=f"generation stopped: {type(e).__name__}: {e}")
            except Exception:
                pass

    def hello(self, session: Session) -> dict:
        e = session.entry
        sk = e.skeleton
        return {"type": "hello", "client": session.id, "fps": self.fps, "model": e.key,
                "models": [{"key": m.key, "label": m.label, "checkpoint": m.checkpoint, "step": m.step} for m in self.models],
                "skeleton": {"names": list(sk.names), "parents": list(sk.parents), "heels": list(sk.heels)},
                "lose": list(LOSE_SETTINGS), "groups": {k: list(v) for k, v in sk.groups.items()},
                "temperature": session.generator.temperature, "limits": self.limits.__dict__,
                "max_upload_bytes": self.cfg.max_upload_bytes}


def _response(status: int, body: bytes, content_type: str) -> Any:
    import email.utils
    import http

    from websockets.datastructures import Headers
    from websockets.http11 import Response

    headers = Headers([("Date", email.utils.formatdate(usegmt=True)), ("Connection", "close"),
                       ("Content-Length", str(len(body))), ("Content-Type", content_type),
                       ("Cache-Control", "no-cache")])
    return Response(status, http.HTTPStatus(status).phrase, headers, body)


# --- the job ---------------------------------------------------------------------------------


async def _serve(cfg: PlayConfig, ready: Any = None) -> None:
    server = PlayServer(cfg)
    await server.start()
    try:
        models = ", ".join(f"{e.label} ({e.checkpoint})" for e in server.models)
        print(f"graphmoglow play: {server.url}  models {models}, {server.fps:g} fps, "
              f"at most {cfg.max_clients} clients (Ctrl-C stops)", flush=True)
        if ready is not None:
            ready(server)
        await asyncio.Future()  # until cancelled
    finally:
        await server.close()


def serve(cfg: PlayConfig) -> None:
    """Run the server of `cfg` until interrupted (opening the page unless ``no_browser``)."""
    def opened(server: PlayServer) -> None:
        if not cfg.no_browser:
            import webbrowser

            webbrowser.open(server.url)

    try:
        asyncio.run(_serve(cfg, opened))
    except KeyboardInterrupt:
        print("graphmoglow play: stopped", flush=True)


# --- command line ----------------------------------------------------------------------------


def add_play_arguments(p: argparse.ArgumentParser) -> None:
    d = PlayConfig
    p.add_argument("--checkpoint", default=d.checkpoint, help=f"the model the page starts with (default {d.checkpoint})")
    p.add_argument("--compare", default=d.compare,
                   help=f"a second model for the page's model switch, or 'none' (default {d.compare})")
    p.add_argument("--host", default=d.host, help=f"address to listen on (default {d.host}: this machine only)")
    p.add_argument("--port", type=int, default=d.port, help=f"TCP port, 0 = any free one (default {d.port})")
    p.add_argument("--no-browser", action="store_true", default=d.no_browser, help="do not open the page in a browser")
    p.add_argument("--max-clients", type=int, default=d.max_clients,
                   help=f"simultaneous clients, each with its own generator thread (default {d.max_clients})")
    p.add_argument("--fps", type=float, default=d.fps, help="frames per second streamed (default: the model's data rate, 20)")
    p.add_argument("--max-upload-mb", type=float, default=d.max_upload_mb,
                   help=f"largest file a client may open on the page, MiB (default {d.max_upload_mb:g})")
    p.add_argument("--temperature", type=float, default=d.temperature,
                   help=f"latent standard deviation a client starts with (default {d.temperature:g})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"seed of the latent draws (default {d.seed})")


def play_command(args: argparse.Namespace) -> int:
    from ..cli import config_from_args

    cfg = config_from_args(PlayConfig, args)
    cfg.check()
    serve(cfg)
    return 0
