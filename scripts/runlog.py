#!/usr/bin/env python3
"""Reads a run log (run.bin, docs/runlog.md) with nothing but the standard
library and prints the run's minimum separation, re-computed from the exact
B-splines: every pair of executed segments of every update, sampled every 5 ms
and refined by golden section.

usage: scripts/runlog.py RUN_DIR_OR_RUN_BIN
"""

import math
import struct
import sys
import zlib


class Reader:
    """bincode with fixed-width little-endian integers (docs/runlog.md)."""

    def __init__(self, data):
        self.d, self.i = data, 0

    def take(self, n):
        if self.i + n > len(self.d):
            raise ValueError("record too short")
        b = self.d[self.i:self.i + n]
        self.i += n
        return b

    def u8(self):
        return self.take(1)[0]

    def u16(self):
        return struct.unpack("<H", self.take(2))[0]

    def u32(self):
        return struct.unpack("<I", self.take(4))[0]

    def u64(self):
        return struct.unpack("<Q", self.take(8))[0]

    def f64(self):
        return struct.unpack("<d", self.take(8))[0]

    def boolean(self):
        return self.u8() != 0

    def string(self):
        return self.take(self.u64()).decode("utf-8")

    def vec(self, item):
        return [item() for _ in range(self.u64())]

    def option(self, item):
        return item() if self.u8() else None

    def xy(self):
        return (self.f64(), self.f64())


def header(r):
    h = {}
    h["log_version"] = r.u32()
    for k in ["scenario", "engine", "clock", "solver"]:
        h[k] = r.string()
    h["seed"] = r.u64()
    for k in ["created_utc", "host", "version"]:
        h[k] = r.string()
    h["command_line"] = r.vec(r.string)
    h["config_toml"] = r.string()
    for k in ["t_c_s", "t_p_s", "v_max_mps", "d_safe_m", "xi_m", "r_com_m"]:
        h[k] = r.f64()
    h["floor_min"], h["floor_max"] = r.xy(), r.xy()
    h["resources"] = r.vec(lambda: (r.string(), r.xy(), r.xy()))
    h["obstacles"] = r.vec(lambda: (r.xy(), r.f64()))
    h["specs"] = r.vec(
        lambda: (r.u16(), r.xy(), r.f64(), r.f64(), r.vec(r.u8), r.vec(r.f64))
    )
    h["initial_wait_s"] = r.vec(r.f64)
    h["knots"] = r.vec(lambda: r.vec(r.f64))
    return h


def trajectory(r):
    return {"t0": r.f64(), "T": r.f64(), "points": r.vec(r.xy)}


def agent(r):
    a = {"agent": r.u16(), "resource_before": r.u8(), "resource": r.u8()}
    a["rank"], a["sch"] = r.u16(), r.boolean()
    a["stalled"], a["yielding"] = r.boolean(), r.u8()
    a["conflicts"], a["hp"] = r.vec(r.u16), r.vec(r.u16)
    a["n_conflicts"], a["n_neighbours"] = r.u32(), r.u32()
    for k in ["step1_us", "step2_us", "step1_start_ns", "step2_start_ns"]:
        a[k] = r.u64()
    a["searched_step1"], a["searched_step2"] = r.boolean(), r.boolean()
    a["violation_m"] = r.f64()
    for k in ["stopped", "missed_step1", "missed_step2"]:
        a[k] = r.boolean()
    a["arrival_s"] = r.option(r.f64)
    a["final"] = trajectory(r)
    a["executed"] = r.option(r.xy)
    a["presumed"] = r.option(lambda: trajectory(r))
    return a


def update(r):
    u = {"cycle": r.u64(), "tau_s": r.f64()}
    for k in ["supervisor_us", "cycle_us", "tick_ns", "end_ns"]:
        u[k] = r.u64()
    u["waits_s"] = r.vec(r.f64)
    u["released"] = r.vec(r.u16)
    u["agents"] = r.vec(lambda: agent(r))
    u["resting"] = r.vec(lambda: (r.u16(), r.xy()))
    u["failed"] = r.vec(r.u16)
    u["queued"] = r.vec(lambda: (r.u16(), r.u8(), r.f64(), r.f64()))
    return u


def read(path):
    """The header and the whole updates; where reading stopped, if early."""
    data = open(path, "rb").read()
    if data[:8] != b"AGVLOG01":
        raise SystemExit(f"{path}: not a run log")
    at, head, updates, stopped = 8, None, [], None
    while at < len(data):
        if at + 8 > len(data):
            stopped = (at, "cut in a record's length")
            break
        n, crc = struct.unpack("<II", data[at:at + 8])
        payload = data[at + 8:at + 8 + n]
        if len(payload) < n:
            stopped = (at, "a record cut short")
            break
        if zlib.crc32(payload) != crc:
            stopped = (at, "checksum mismatch")
            break
        r = Reader(payload)
        kind = r.u32()
        if kind == 0:
            head = header(r)
        elif kind == 1:
            updates.append(update(r))
        elif kind == 2:
            pass
        at += 8 + n
    return head, updates, stopped


def position(knots, tr, t):
    """De Boor on the clamped cubic B-spline; before t0 the start, after the end the end."""
    pts, n = tr["points"], len(tr["points"])
    u = knots[n]
    s = min(max((t - tr["t0"]) / tr["T"], 0.0), 1.0)
    span = n - 1
    for l in range(3, n):
        if s < u[l + 1]:
            span = l
            break
    d = [list(pts[span - 3 + j]) for j in range(4)]
    for k in range(1, 4):
        for j in range(3, k - 1, -1):
            lo, hi = u[j + span - 3], u[j + 1 + span - k]
            a = (s - lo) / (hi - lo) if hi > lo else 0.0
            d[j] = [d[j - 1][0] * (1 - a) + d[j][0] * a, d[j - 1][1] * (1 - a) + d[j][1] * a]
    return d[3]


def least(a, b, f, dt=0.005):
    steps = max(1, math.ceil((b - a) / dt))
    h = (b - a) / steps
    tk, fk = a, f(a)
    for k in range(1, steps + 1):
        t = b if k == steps else a + k * h
        v = f(t)
        if v < fk:
            tk, fk = t, v
    lo, hi = max(tk - h, a), min(tk + h, b)
    g = 0.618033988749895
    for _ in range(40):
        m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
        if f(m1) < f(m2):
            hi = m2
        else:
            lo = m1
    t = 0.5 * (lo + hi)
    return (t, f(t)) if f(t) < fk else (tk, fk)


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else "run.bin"
    if not path.endswith(".bin"):
        path = path.rstrip("/") + "/run.bin"
    head, updates, stopped = read(path)
    knots = head["knots"]
    reach = max(head["r_com_m"], 2 * head["d_safe_m"])
    best = None
    for u in updates:
        pieces = [
            (a["agent"], a["final"], a["executed"][0], a["executed"][1])
            for a in u["agents"]
            if a["executed"] is not None
        ]
        for agent_id, q in u["resting"]:
            hold = {"t0": u["tau_s"], "T": 1.0, "points": [q] * 4}
            pieces.append((agent_id, hold, u["tau_s"], u["tau_s"] + head["t_c_s"]))
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                (ai, ti, fi, ei), (aj, tj, fj, ej) = pieces[i], pieces[j]
                a, b = max(fi, fj), min(ei, ej)
                if b < a:
                    continue

                def dist(t):
                    p, q = position(knots, ti, t), position(knots, tj, t)
                    return math.hypot(p[0] - q[0], p[1] - q[1])

                t, d = least(a, b, dist)
                if d < reach and (best is None or d < best[0]):
                    best = (d, min(ai, aj), max(ai, aj), t)
    print(f"{len(updates)} updates of {len(head['specs'])} agents ({head['scenario']}, seed {head['seed']})")
    if stopped:
        print(f"stopped at byte {stopped[0]}: {stopped[1]}")
    if best is None:
        print("min_separation_m -")
    else:
        print(f"min_separation_m {best[0]:.6f} (A{best[1]} and A{best[2]} at {best[3]:.3f} s)")


if __name__ == "__main__":
    main()
