#!/usr/bin/env python3
"""A Wi-Fi-like TCP link where the kernel has no netem: a relay that delays
every chunk by DELAY +- JITTER (uniform, in order, as TCP delivers) and, with
probability LOSS, by a retransmission timeout more (what a lost segment costs
a TCP stream: Linux's minimum RTO, 200 ms). Not netem: it shapes what the
application sees of a lossy link, not the packets themselves.

  scripts/wifi-relay.py LISTEN_HOST:PORT TARGET_HOST:PORT [--delay-ms 5]
                        [--jitter-ms 2] [--loss 0.01] [--seed 1]

Point the orchestrator's [[hosts]] endpoint at LISTEN; the host listens on
TARGET. Stops on SIGINT/SIGTERM.
"""
import argparse
import asyncio
import random
import signal
import time

RTO_S = 0.2


def split(addr):
    host, port = addr.rsplit(":", 1)
    return host, int(port)


async def pump(reader, writer, args, rng):
    """Copies reader to writer, each chunk released at its delayed time, in order."""
    queue = asyncio.Queue()

    async def release():
        while True:
            at, data = await queue.get()
            if data is None:
                break
            wait = at - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
        writer.close()

    sender = asyncio.create_task(release())
    last = 0.0
    try:
        while True:
            data = await reader.read(65536)
            if not data:
                break
            delay = (args.delay_ms + rng.uniform(-args.jitter_ms, args.jitter_ms)) / 1e3
            if rng.random() < args.loss:
                delay += RTO_S
            last = max(last, time.monotonic() + max(delay, 0.0))
            await queue.put((last, data))
    except (ConnectionError, OSError):
        pass
    await queue.put((0.0, None))
    await sender


async def main():
    p = argparse.ArgumentParser()
    p.add_argument("listen")
    p.add_argument("target")
    p.add_argument("--delay-ms", type=float, default=5.0)
    p.add_argument("--jitter-ms", type=float, default=2.0)
    p.add_argument("--loss", type=float, default=0.01)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    rng = random.Random(args.seed)
    target = split(args.target)

    async def serve(reader, writer):
        try:
            up_r, up_w = await asyncio.open_connection(*target)
        except OSError:
            writer.close()
            return
        await asyncio.gather(pump(reader, up_w, args, rng), pump(up_r, writer, args, rng))

    server = await asyncio.start_server(serve, *split(args.listen))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with server:
        await stop.wait()


if __name__ == "__main__":
    asyncio.run(main())
