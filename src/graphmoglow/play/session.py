"""One connected client of `graphmoglow play`: its generator, worker thread, stream and messages.

Where it sits: `server.PlayServer` makes one `Session` per WebSocket client and hands it
every message the client sends; the session owns the client's `engine.LiveGenerator` and
the one worker thread it runs on, paces the client's frame stream (`LEAD_FRAMES` generated
ahead, each sent at its deadline, a clock restarted beyond `CATCH_UP_S` behind), answers the
protocol's text messages (`parse_message` checks them; the protocol is in `server`'s
docstring) and reads uploaded files through `fillview`.  A bad message raises `ClientError`,
which the server answers with an ``error`` message.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import GraphMoGlowError
from .engine import LOSE_SETTINGS, LiveGenerator, parse_steer, save_recording

if TYPE_CHECKING:
    from .server import PlayServer

#: The frame-rate window of ``/stats`` (seconds).
FPS_WINDOW_S = 2.0
#: A stream at most this far behind its schedule (a stall: the machine busy elsewhere) sends
#: the frames due at once, so the motion stays in real time; further behind, it restarts its
#: clock (seconds).
CATCH_UP_S = 1.0
#: Frames generated ahead of their send time (each is one frame of steering latency).
LEAD_FRAMES = 3
#: Largest text (JSON) message accepted (bytes).
TEXT_LIMIT = 64 * 1024
UPLOAD_SUFFIXES = (".npz", ".bvh")
MESSAGE_TYPES = ("control", "settings", "reset", "pause", "record", "download", "open", "view")


class ClientError(GraphMoGlowError):
    """A bad message from a client: answered with an ``error`` message."""


class Session:
    """One connected client: its generator, its worker thread, its stream and its counters."""

    def __init__(self, server: "PlayServer", ident: int, ws: Any):
        self.server, self.id, self.ws = server, ident, ws
        self.entry = server.models[0]
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"play-client-{ident}")
        self.generator: LiveGenerator | None = LiveGenerator(
            self.entry.model, self.entry.skeleton, server.fps, self.entry.key, server.cfg.temperature,
            server.cfg.seed, server.limits)
        self.connected = time.monotonic()
        self.started = asyncio.get_running_loop().time()  # the clock of the frames' ``sent_ms``
        self.sent: deque[float] = deque(maxlen=int(server.fps * FPS_WINDOW_S * 4) + 8)
        self.gen_ms: deque[float] = deque(maxlen=100)
        self.frames = 0
        self.live = asyncio.Event()
        self.live.set()
        self.upload: dict | None = None  # an announced file waiting for its bytes
        self.sequence: Any = None  # the last opened file, for ``view``
        self.task: asyncio.Task | None = None
        self.queue: asyncio.Queue = asyncio.Queue(maxsize=LEAD_FRAMES)
        self.epoch = 0  # bumped by a reset: frames of an older epoch are dropped

    # --- the stream ---------------------------------------------------------------------

    async def stream(self) -> None:
        """Two loops: `_produce` keeps up to `LEAD_FRAMES` frames generated ahead, this one
        sends them on schedule.  The lead absorbs a slow step on a busy machine; it costs
        at most that many frames of steering latency."""
        producer = asyncio.create_task(self._produce())
        try:
            await self._send_on_schedule()
        finally:
            producer.cancel()

    def _step(self) -> tuple[int, dict]:
        return self.epoch, self.generator.step()

    def _restart(self, fn: Any, *args: Any) -> Any:
        """`fn(*args)` on the worker thread, after which frames generated before it are stale."""
        out = fn(*args)
        self.epoch += 1
        return out

    async def _produce(self) -> None:
        while True:
            await self.live.wait()
            await self.queue.put(await self.run(self._step))

    async def _send_on_schedule(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.server.fps
        deadline = loop.time()
        while True:
            if not self.live.is_set():
                await self.live.wait()
                deadline = loop.time()
            epoch, frame = await self.queue.get()
            if epoch != self.epoch:
                continue  # made before a reset
            delay = deadline - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -CATCH_UP_S:
                deadline = loop.time()
            if not self.live.is_set() or epoch != self.epoch:
                continue
            now = loop.time()
            sent_ms = round(1000 * (now - self.started), 1)
            await self.ws.send(json.dumps({"type": "frame", "sent_ms": sent_ms, **frame}))
            self.sent.append(now)
            self.gen_ms.append(frame["gen_ms"])
            self.frames += 1
            deadline += period

    async def run(self, fn: Any, *args: Any) -> Any:
        """`fn(*args)` on this client's worker thread (after any step in progress)."""
        return await asyncio.get_running_loop().run_in_executor(self.executor, fn, *args)

    def fps(self) -> float:
        """Frames sent per second over the last `FPS_WINDOW_S` seconds."""
        now = asyncio.get_running_loop().time() if self.sent else 0.0
        recent = [t for t in self.sent if now - t <= FPS_WINDOW_S]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / (recent[-1] - recent[0])

    def stats(self) -> dict:
        return {"id": self.id, "fps": round(self.fps(), 2), "frames": self.frames, "model": self.entry.key,
                "paused": not self.live.is_set(), "connected_s": round(time.monotonic() - self.connected, 1),
                "gen_ms": round(sum(self.gen_ms) / len(self.gen_ms), 2) if self.gen_ms else None}

    def close(self) -> None:
        """Stop the stream and free the generator and the thread."""
        if self.task is not None:
            self.task.cancel()
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.generator = None
        self.sequence = None

    # --- messages -----------------------------------------------------------------------

    async def send(self, **msg: Any) -> None:
        await self.ws.send(json.dumps(msg))

    async def handle_text(self, text: str) -> None:
        if len(text) > TEXT_LIMIT:
            raise ClientError(f"message of {len(text)} characters; text messages may have at most {TEXT_LIMIT}")
        msg = parse_message(text)
        kind = msg["type"]
        if kind == "control":
            self.generator.set_steer(parse_steer(msg))
        elif kind == "settings":
            await self.settings(msg)
        elif kind == "reset":
            await self.run(self._restart, self.generator.reset)
            await self.send(type="status", message="reset", reset=True)
        elif kind == "pause":
            on = _flag(msg, "on")
            (self.live.clear if on else self.live.set)()
        elif kind == "record":
            on = _flag(msg, "on")
            if on:
                await self.run(self.generator.start_recording)
                await self.send(type="status", message="recording", recording=0)
            else:
                n = await self.run(self.generator.stop_recording)
                await self.send(type="status", message=f"recorded {n} frames", recorded=n)
        elif kind == "download":
            fmt = msg.get("format")
            name, data = await self.run(save_recording, self.generator, fmt)
            await self.send(type="file", name=name, size=len(data))
            await self.ws.send(data)
        elif kind == "open":
            self.announce(msg)
            await self.send(type="ready", name=self.upload["name"])
        elif kind == "view":
            if self.sequence is None:
                raise ClientError("no file is open")
            index = msg.get("index", 0)
            if not isinstance(index, int) or isinstance(index, bool):
                raise ClientError(f"index must be an integer, got {index!r}")
            from .fillview import view

            await self.send(**await self.run(view, self.sequence, index, Path(self.sequence.path).name))

    async def settings(self, msg: dict) -> None:
        unknown = set(msg) - {"type", "model", "temperature", "lose"}
        if unknown:
            raise ClientError(f"settings: unknown field(s) {', '.join(sorted(unknown))}; expected model, temperature, lose")
        if "model" in msg:
            entry = next((e for e in self.server.models if e.key == msg["model"]), None)
            if entry is None:
                keys = ", ".join(e.key for e in self.server.models)
                raise ClientError(f"model {msg['model']!r} is not loaded; choose {keys}")
            if entry is not self.entry:
                # The motion goes on: frames already made by the old model are still sent.
                await self.run(self.generator.set_model, entry.model, entry.skeleton, entry.key)
                self.entry = entry
        if "temperature" in msg:
            await self.run(self.generator.set_temperature, msg["temperature"])
        if "lose" in msg:
            if not isinstance(msg["lose"], str):
                raise ClientError(f"lose must be one of {', '.join(LOSE_SETTINGS)}")
            await self.run(self.generator.set_lose, msg["lose"])
        g = self.generator
        await self.send(type="status", message="settings", model=self.entry.key, temperature=g.temperature, lose=g.lose)

    def announce(self, msg: dict) -> None:
        name, size = msg.get("name"), msg.get("size")
        if not isinstance(name, str) or not name.lower().endswith(UPLOAD_SUFFIXES):
            raise ClientError(f"open: name must end with {' or '.join(UPLOAD_SUFFIXES)}, got {name!r}")
        if not isinstance(size, int) or isinstance(size, bool) or size <= 0:
            raise ClientError(f"open: size must be a positive integer (bytes), got {size!r}")
        limit = self.server.cfg.max_upload_bytes
        if size > limit:
            raise ClientError(f"{Path(name).name}: {size / 2**20:.1f} MiB; uploads may have at most {limit / 2**20:g} MiB "
                              "(--max-upload-mb)")
        for key in ("mask", "gaps"):
            if msg.get(key) is not None and not isinstance(msg[key], str):
                raise ClientError(f"open: {key} must be a string")
        index = msg.get("index", 0)
        if not isinstance(index, int) or isinstance(index, bool):
            raise ClientError(f"open: index must be an integer, got {index!r}")
        self.upload = {"name": Path(name).name, "size": size, "mask": msg.get("mask") or "",
                       "gaps": msg.get("gaps") or "", "index": index}

    async def handle_binary(self, data: bytes) -> None:
        upload, self.upload = self.upload, None
        if upload is None:
            raise ClientError("binary message without an 'open' message announcing it")
        if len(data) != upload["size"]:
            raise ClientError(f"{upload['name']}: announced {upload['size']} bytes, received {len(data)}")
        await self.send(type="status", message=f"reading {upload['name']}")
        payload = await self.run(self._open, upload, data)
        await self.send(**payload)

    def _open(self, upload: dict, data: bytes) -> dict:
        from .fillview import fill_bvh, read_npz, view

        suffix = Path(upload["name"]).suffix.lower()
        with tempfile.TemporaryDirectory(prefix="graphmoglow-play-") as tmp:
            path = Path(tmp) / f"upload{suffix}"
            path.write_bytes(data)  # a private scratch copy for the readers, never a result
            try:
                if suffix == ".npz":
                    seq = read_npz(path)
                else:
                    e = self.entry
                    seq = fill_bvh(path, e.model, e.skeleton, e.fps, upload["mask"] or "none", upload["gaps"] or None,
                                   seed=self.server.cfg.seed)
            except GraphMoGlowError as err:  # name the client's file, not the scratch copy
                raise ClientError(str(err).replace(str(path), upload["name"])) from None
        seq.path = upload["name"]
        payload = view(seq, upload["index"], upload["name"])
        self.sequence = seq
        return payload


def _flag(msg: dict, key: str) -> bool:
    v = msg.get(key)
    if not isinstance(v, bool):
        raise ClientError(f"{msg['type']}: {key!r} must be true or false, got {v!r}")
    return v


def _no_constants(name: str) -> Any:
    raise ClientError(f"not a number: {name} (JSON has no NaN or Infinity)")


def parse_message(text: str) -> dict:
    """A client's JSON message as a dict with a known ``type``; else a `ClientError`."""
    try:
        msg = json.loads(text, parse_constant=_no_constants)
    except json.JSONDecodeError as e:
        raise ClientError(f"not JSON: {e.msg} at character {e.pos}") from None
    if not isinstance(msg, dict):
        raise ClientError(f"a message must be a JSON object, got {type(msg).__name__}")
    kind = msg.get("type")
    if kind not in MESSAGE_TYPES:
        raise ClientError(f"unknown message type {kind!r}; expected one of {', '.join(MESSAGE_TYPES)}")
    return msg
