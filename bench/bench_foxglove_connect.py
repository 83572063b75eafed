"""How often a Foxglove client's subscription is refused when it connects while channels
are added, against a server started after its channels exist (the foxglove bridge's order).

    . ./env.sh && python bench/bench_foxglove_connect.py [--connections 100] [--channels 10]
        [--out FILE]

Each connection gets a new foxglove-sdk server on a free loopback port and a WebSocket
client (the `websockets` package) that subscribes to every channel as soon as it is
advertised, as Foxglove's panels do.

- ``during``: the server starts, the client connects, and a thread adds ``--channels``
  channels 0-10 ms after the server started (the offset steps through that range), 0.3 ms
  apart: channels added while the connection is being set up.
- ``before``: the channels are added, then the server starts, then the client connects.

Prints, per order, how many connections had a subscription refused ("unknown channel", a
status message of level error) and how many subscriptions were refused in all; writes them
to --out (default: a new build/bench/foxglove_connect_<time>.json) with the machine's load.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time

from benchlib import load, out_path, parser

#: how long a client listens after connecting, s
LISTEN_S = 0.3
#: the ``during`` order's channel offsets step through 0 .. 20 * this, s
OFFSET_STEP_S = 0.0005
#: time between two added channels, s
CHANNEL_GAP_S = 0.0003
ERROR_LEVEL = 2


def _channels(foxglove, context, n: int) -> list:
    schema = foxglove.Schema(name="bench", encoding="jsonschema", data=b"{}")
    out = []
    for i in range(n):
        out.append(foxglove.Channel(f"/bench_{i}", schema=schema, message_encoding="json",
                                    context=context))
        time.sleep(CHANNEL_GAP_S)
    return out


async def _client(port: int) -> tuple[int, int]:
    """Connect, subscribe to each advertised channel at once; (advertised, refused)."""
    import websockets

    ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
    advertised = refused = sub_id = 0
    end = time.monotonic() + LISTEN_S
    async with ws:
        while time.monotonic() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), LISTEN_S)
            except TimeoutError:
                continue
            if not isinstance(frame, str):
                continue
            op = json.loads(frame)
            if op["op"] == "advertise":
                subs = []
                for ch in op["channels"]:
                    advertised += 1
                    sub_id += 1
                    subs.append({"id": sub_id, "channelId": ch["id"]})
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif op["op"] == "status" and op.get("level") == ERROR_LEVEL:
                refused += 1
    return advertised, refused


def connection(order: str, index: int, n_channels: int) -> tuple[int, int]:
    import foxglove

    context = foxglove.Context()
    held: list = []
    if order == "before":
        held = _channels(foxglove, context, n_channels)
    server = foxglove.start_server(name="bench", host="127.0.0.1", port=0, context=context)
    adder = None
    if order == "during":
        offset_s = (index % 20) * OFFSET_STEP_S

        def add() -> None:
            time.sleep(offset_s)
            held.extend(_channels(foxglove, context, n_channels))

        adder = threading.Thread(target=add, daemon=True)
        adder.start()
    try:
        return asyncio.run(_client(server.port))
    finally:
        if adder is not None:
            adder.join()
        server.stop()


def main() -> None:
    p = parser(__doc__, "foxglove_connect")
    p.add_argument("--connections", type=int, default=100, help="connections per order")
    p.add_argument("--channels", type=int, default=10, help="channels per connection")
    args = p.parse_args()
    if args.connections < 1 or args.channels < 1:
        raise SystemExit(f"--connections {args.connections} --channels {args.channels}: "
                         "expected at least 1 each")
    out = out_path(args, "foxglove_connect")
    results = {"connections": args.connections, "channels": args.channels,
               "load_before": load(), "orders": {}}
    for order in ("during", "before"):
        counts = [connection(order, i, args.channels) for i in range(args.connections)]
        hit = sum(1 for _, refused in counts if refused)
        refused = sum(r for _, r in counts)
        advertised = sum(a for a, _ in counts)
        results["orders"][order] = {"connections_refused": hit, "subscriptions_refused":
                                    refused, "advertised": advertised, "load": load()}
        print(f"{order:6}: {hit} of {args.connections} connections had a subscription "
              f"refused ({refused} of {advertised} subscriptions)", flush=True)
    out.write_text(json.dumps(results, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
