"""A stand-in headset: the HTS video client's side of the signaling, with a real aiortc peer (tests, bench).

It does what the Quest app does: ``hello`` → ``hello_ack``, ``start_video``, a ``recvonly`` video
transceiver's offer → the host's ``answer``, then it decodes the frames that arrive.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable

import cv2
import numpy as np
import websockets
from aiortc import RTCPeerConnection, RTCSessionDescription


class HeadsetPeer:
    """One signaling connection and one peer connection; ``async with`` it, then ``frames(n)``."""

    def __init__(self, port: int, session_id: str = "quest-1") -> None:
        self.url = f"ws://127.0.0.1:{port}"
        self.session_id = session_id
        self.messages: list[dict] = []
        self._pc: RTCPeerConnection | None = None
        self._track = None

    async def _send(self, kind: str, payload: dict | None = None) -> None:
        await self._ws.send(json.dumps({"type": kind, "session_id": self.session_id, "payload": payload or {}}))

    async def _expect(self, kind: str, timeout_s: float = 20.0) -> dict:
        while True:
            message = json.loads(await asyncio.wait_for(self._ws.recv(), timeout_s))
            self.messages.append(message)
            if message["type"] == kind:
                return message
            if message["type"] == "error":
                raise AssertionError(f"the host answered an error: {message['payload']}")

    async def __aenter__(self) -> HeadsetPeer:
        self._ws = await websockets.connect(self.url)
        await self._send("hello", {"client": "test-headset"})
        await self._expect("hello_ack")
        await self._send("start_video")
        await self._expect("video_state")
        pc = self._pc = RTCPeerConnection()
        pc.addTransceiver("video", direction="recvonly")
        track: asyncio.Future = asyncio.get_running_loop().create_future()
        pc.on("track", lambda t: track.done() or track.set_result(t))
        await pc.setLocalDescription(await pc.createOffer())
        await self._send("offer", {"sdp": pc.localDescription.sdp})
        answer = await self._expect("answer")
        await pc.setRemoteDescription(RTCSessionDescription(answer["payload"]["sdp"], "answer"))
        self._track = await asyncio.wait_for(track, 20.0)
        return self

    async def frame(self, timeout_s: float = 30.0) -> np.ndarray:
        """The next decoded frame, (H, W, 3) RGB.

        Converted from its YUV planes with OpenCV, not with PyAV's ``to_ndarray(format=…)``: that keeps a
        swscale context in a thread-local of the calling thread, and a process that later forks from
        another thread (``subprocess`` with ``preexec_fn``) hangs in the child freeing it."""
        f = await asyncio.wait_for(self._track.recv(), timeout_s)
        if f.format.name != "yuv420p":
            raise AssertionError(f"the headset decoded {f.format.name}, expected yuv420p")
        w, h = f.width, f.height
        planes = [
            np.frombuffer(p, dtype=np.uint8).reshape(-1, p.line_size)[:rows, :cols]
            for p, rows, cols in zip(f.planes, (h, h // 2, h // 2), (w, w // 2, w // 2), strict=True)
        ]
        i420 = np.concatenate([p.reshape(-1) for p in planes]).reshape(h * 3 // 2, w)
        return cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)

    async def frames(self, n: int, between: Callable[[int], None] | None = None) -> list[np.ndarray]:
        out = []
        for k in range(n):
            out.append(await self.frame())
            if between is not None:
                between(k)
        return out

    async def __aexit__(self, *exc: object) -> None:
        if self._pc is not None:
            await self._pc.close()
        await self._ws.close()
