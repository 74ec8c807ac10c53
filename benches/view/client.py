# A Foxglove WebSocket client of its own (not the server's code), for
# benches/view/live.sh: subscribes to the layout's channels, or to all, and
# writes the frames and bytes it received per second of wall time as JSON.
# python3 client.py HOST:PORT SECONDS layout|all OUT.json
import asyncio, json, sys, time, websockets

async def main(addr, seconds, which, out):
    layout = lambda t: t in ("/scene", "/tf", "/log", "/fleet") or t.startswith("/follower/")
    want = (lambda t: True) if which == "all" else layout
    frames = bytes_ = 0
    per_topic = {}
    subs = {}
    t0 = None
    start = time.time()
    while True:
        try:
            ws = await websockets.connect(f"ws://{addr}", subprotocols=["foxglove.sdk.v1"], max_size=None)
            break
        except Exception:
            if time.time() - start > 120: raise
            await asyncio.sleep(0.1)
    async with ws:
        end = time.time() + seconds
        while time.time() < end:
            try:
                m = await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.time()))
            except asyncio.TimeoutError:
                break
            except websockets.ConnectionClosed:
                print("closed by the server", file=sys.stderr); break
            if isinstance(m, str):
                v = json.loads(m)
                if v.get("op") == "advertise":
                    s = []
                    for c in v["channels"]:
                        if want(c["topic"]):
                            sid = len(subs) + 1
                            subs[sid] = c["topic"]
                            s.append({"id": sid, "channelId": c["id"]})
                    if s:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": s}))
            elif m[0] == 1:
                if t0 is None: t0 = time.time()
                sid = int.from_bytes(m[1:5], "little")
                frames += 1; bytes_ += len(m)
                per_topic[subs[sid]] = per_topic.get(subs[sid], 0) + 1
        dt = time.time() - (t0 or time.time())
    json.dump({"frames_per_s": frames / max(dt, 1e-9), "bytes_per_s": bytes_ / max(dt, 1e-9),
               "seconds": dt, "topics": len(per_topic), "per_topic": per_topic}, open(out, "w"))

asyncio.run(main(sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4]))
