"""Latency of ppme-lsp: from a ``textDocument/didChange`` to its ``publishDiagnostics``.

Starts the real server (``python -m ppme_analysis.lsp.server``) over stdio, opens a
document, then repeatedly sends one small incremental edit and waits for the diagnostics
of that version. The time includes the server's debounce (its default, 50 ms), the
analysis and the JSON round trip. Figures are printed for examples/dem_avalanche.ppme and
for a generated 2,000-line program; targets: median <= 100 ms and <= 500 ms.

    python bench/lsp_latency.py [--repeat 15] [--lines 2000]

Also prints where the analysis time goes (per pass, in this process), since the server's
latency is the pipeline's time plus a constant.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import queue
import statistics
import subprocess
import sys
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
DEM = ROOT / "examples" / "dem_avalanche.ppme"


def generated_program(lines: int = 2000) -> str:
    """A valid, finding-free program of ``lines`` lines (about): params, particle sets, and
    a timeloop with one loop per set doing a chain of local computations, then outputs."""
    n_sets = max(1, lines // 100)
    body = max(4, lines // n_sets - 14)
    text = _program(n_sets, body)
    while text.count("\n") < lines - n_sets:  # top up: one more let per loop
        body += 1
        text = _program(n_sets, body)
    return text


def _program(n_sets: int, body_lines: int) -> str:
    out = ['module generated "a large generated scene for benchmarks"', ""]
    out += ["param dt: [s] = 1e-4", "param L: [m] = 1"]
    for i in range(n_sets):
        out.append(f"param k{i}: [1/s] = {1 + i % 7}.5  \"rate {i}\"")
        out.append(f"param c{i}: [m/s] = 0.{i % 9 + 1}")
    out += ["", "domain box = [0, 1] x [0, 1] x [0, 1] [m] periodic", ""]
    for i in range(n_sets):
        out.append(f"particles s{i} on grid(4, 4, 4) in box:")
        out.append("    v: vector [m/s] = 0")
        out.append("    u: scalar [1] = 1")
        out.append("    w: scalar [1] = 0")
        out.append("")
    out.append("timeloop step dt for 100:")
    for i in range(n_sets):
        out.append(f"    foreach p in s{i}:")
        out.append(f"        let a0 = p.u k{i} dt")
        for j in range(1, body_lines):
            out.append(f"        let a{j} = a{j - 1} + k{i} dt p.w - (c{i} dt / L) a{j - 1}")
        out.append(f"        p.w = a{body_lines - 1}")
        out.append(f"        p.u = p.u + norm(p.v) dt / L")
        out.append(f"        p.v = p.v")
    # Everything computed is observed, so the scene is clean (no liveness findings).
    out.append("    every 10 steps:")
    out.append('        output "observables":')
    for i in range(n_sets):
        out.append(f"            u{i} = sum(p.u for p in s{i})")
        out.append(f"            w{i} = sum(p.w for p in s{i})")
        out.append(f"            v{i} = sum(p.v.x for p in s{i})")
    return "\n".join(out) + "\n"


class StdioClient:
    """The least JSON-RPC client that can drive the server: requests, notifications, and a
    reader thread that queues the publishDiagnostics it receives."""

    def __init__(self, cmd):
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        self.published: "queue.Queue[tuple[float, dict]]" = queue.Queue()
        self.responses: dict[int, dict] = {}
        self.cv = threading.Condition()
        self.next_id = 1
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        out = self.proc.stdout
        while True:
            header = b""
            while not header.endswith(b"\r\n\r\n"):
                ch = out.read(1)
                if not ch:
                    return
                header += ch
            length = next(int(l.split(b":")[1]) for l in header.split(b"\r\n") if l.lower().startswith(b"content-length"))
            msg = json.loads(out.read(length))
            now = time.perf_counter()
            if msg.get("method") == "textDocument/publishDiagnostics":
                self.published.put((now, msg["params"]))
            elif "id" in msg and "method" not in msg:
                with self.cv:
                    self.responses[msg["id"]] = msg
                    self.cv.notify_all()
            elif "id" in msg:  # a request from the server (registerCapability...): accept
                self._send({"jsonrpc": "2.0", "id": msg["id"], "result": None})

    def _send(self, obj):
        data = json.dumps(obj).encode("utf-8")
        self.proc.stdin.write(b"Content-Length: %d\r\n\r\n" % len(data) + data)
        self.proc.stdin.flush()

    def request(self, method, params):
        rid = self.next_id
        self.next_id += 1
        self._send({"jsonrpc": "2.0", "id": rid, "method": method, "params": params})
        with self.cv:
            self.cv.wait_for(lambda: rid in self.responses, timeout=120)
            return self.responses.pop(rid, None)

    def notify(self, method, params):
        self._send({"jsonrpc": "2.0", "method": method, "params": params})

    def wait_published(self, uri, version, timeout=120.0):
        deadline = time.perf_counter() + timeout
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                raise TimeoutError(f"no diagnostics for version {version}")
            t, params = self.published.get(timeout=left)
            if params["uri"] == uri and params.get("version") == version:
                return t, params["diagnostics"]

    def close(self):
        try:
            self.request("shutdown", None)
            self.notify("exit", None)
            self.proc.wait(timeout=10)
        except Exception:  # noqa: BLE001 - the bench is over either way
            self.proc.kill()


def measure(client: StdioClient, uri: str, text: str, repeat: int) -> list[float]:
    client.notify("textDocument/didOpen", {"textDocument": {"uri": uri, "languageId": "ppme", "version": 1, "text": text}})
    client.wait_published(uri, 1)
    # A realistic edit: retype one digit of the time step (`dt = 1e-4` <-> `2e-4`), a
    # change that alters what the stability checks compute.
    at = text.index("param dt: [s] = 1e-4") + len("param dt: [s] = ")
    line = text.count("\n", 0, at)
    char = len(text[text.rfind("\n", 0, at) + 1: at].encode("utf-16-le")) // 2
    times = []
    for v in range(2, repeat + 2):
        digit = "2" if v % 2 == 0 else "1"
        change = {"range": {"start": {"line": line, "character": char},
                            "end": {"line": line, "character": char + 1}}, "text": digit}
        t0 = time.perf_counter()
        client.notify("textDocument/didChange", {"textDocument": {"uri": uri, "version": v}, "contentChanges": [change]})
        t1, _ = client.wait_published(uri, v)
        times.append(t1 - t0)
        time.sleep(0.05)  # let the server settle: each change is measured alone
    return times


def pass_times(text: str) -> list[tuple[str, float]]:
    from ppme_analysis import passes, pipeline

    ctx = passes.Context(source=text, path="bench.ppme")
    out = []
    for name in passes.PIPELINE:
        cls = passes.get_pass(name)
        if cls is not None:
            t = time.perf_counter()
            ctx.current_pass = name
            cls().apply(ctx)
            out.append((name, (time.perf_counter() - t) * 1000))
        if name == pipeline.STOP_LINT:
            break
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--lines", type=int, default=2000)
    args = ap.parse_args(argv)

    big = generated_program(args.lines)
    cases = [("examples/dem_avalanche.ppme", DEM.read_text(encoding="utf-8"), 100.0),
             (f"generated ({big.count(chr(10))} lines)", big, 500.0)]
    client = StdioClient([sys.executable, "-m", "ppme_analysis.lsp.server"])
    root = pathlib.Path(os.getcwd())
    client.request("initialize", {"processId": os.getpid(), "rootUri": root.as_uri(), "capabilities": {}})
    client.notify("initialized", {})
    ok = True
    try:
        for i, (name, text, target) in enumerate(cases):
            uri = (root / f"bench_{i}.ppme").as_uri()
            times = measure(client, uri, text, args.repeat if i == 0 else max(5, args.repeat // 3))
            med = statistics.median(times) * 1000
            verdict = "ok" if med <= target else "OVER TARGET"
            ok &= med <= target
            print(f"{name:36s} median {med:7.1f} ms  (min {min(times) * 1000:.1f}, max {max(times) * 1000:.1f}, "
                  f"n={len(times)}; target <= {target:.0f} ms: {verdict})")
            pass_times(text)  # warm: the first run loads the grammar and unit tables
            breakdown = pass_times(text)
            print(" " * 38 + "pipeline in-process: " + ", ".join(f"{n} {ms:.0f}" for n, ms in breakdown)
                  + f" = {sum(ms for _, ms in breakdown):.0f} ms")
    finally:
        client.close()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
