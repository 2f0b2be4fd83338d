"""A Foxglove WebSocket client in a few lines (no Sprout code): connects to
`sprout record --foxglove` / `sprout run --foxglove`, subscribes to the
given channels and prints each message as one JSON line
`{"topic": ..., "log_time": ..., "message": {...}}`, until the server
closes (the recording ended).

    pip install websockets
    python3 examples/python/foxglove_client.py ws://127.0.0.1:8765 /plant/state /scene

It speaks the SDK's subprotocol `foxglove.sdk.v1`: the server first sends
`serverInfo` and `advertise` (JSON text), the client sends `subscribe`, and
each message then arrives as binary: opcode 1 (u8), subscription id (u32
LE), log time (u64 LE, ns), the message bytes (JSON here).
"""

import asyncio
import json
import struct
import sys

import websockets


async def main(url, topics, count, seconds):
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        by_sub, subscribed, printed = {}, set(), 0
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while loop.time() < end and (count is None or printed < count):
            try:
                m = await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - loop.time()))
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                break  # the server stopped: the recording ended
            if isinstance(m, str):
                op = json.loads(m)
                if op.get("op") == "advertise":
                    subs = []
                    for ch in op["channels"]:
                        if ch["topic"] in topics and ch["topic"] not in subscribed:
                            sid = len(by_sub) + 1
                            by_sub[sid] = ch["topic"]
                            subscribed.add(ch["topic"])
                            subs.append({"id": sid, "channelId": ch["id"]})
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        if subscribed == set(topics):
                            print(json.dumps({"subscribed": sorted(subscribed)}), flush=True)
                continue
            op, sid, t = struct.unpack_from("<BIQ", m)
            if op != 1 or sid not in by_sub:
                continue
            print(json.dumps({"topic": by_sub[sid], "log_time": t,
                              "message": json.loads(m[13:])}), flush=True)
            printed += 1


if __name__ == "__main__":
    url, topics = sys.argv[1], sys.argv[2:]
    asyncio.run(main(url, topics, None, 3600.0))
