"""Planner service benchmark: every figure side by side in one run, printed, never asserted.

0. a reference figure for the machine's speed at the time (one small numpy call), since a shared
   machine can run 2x slower at times and every figure below moves with it;
1. the planner in process: ``decide`` on an 18-object scene graph (p50/p99);
2. the same through ``pickgraph serve`` on loopback zenoh (p50/p99, the service's overhead, and
   where the time goes inside the service: queue, parse and checks, policy), and the floor: a bare
   zenoh-python echo of the same request and reply sizes through the same session setup (the
   service's ``zenoh_config``, the client's), answered from zenoh's callback and, as the service
   must to batch, from a worker thread fed by a queue; the lowest round trip any Python zenoh
   service can have here, hence the lowest ratio of round trip to in-process decision;
3. throughput of 16 concurrent clients, each with its own session and its own 18-object task,
   against one client (batching at work), and the service's CPU per request;
4. the same policy built from PyTorch Geometric's SAGEConv on the fully connected graph, with our
   weights copied in and the same inputs, against our dense layers (needs torch_geometric);
5. with ``--frames``: raw vs PNG encoding of a 640x480 RGB-D frame.

Targets (not checked here): zenoh p50 <= 1 ms and p99 <= 3 ms, overhead <= 0.5 ms p50, 16 clients
>= 5x one client's throughput; issue #11 item 9: the zenoh round trip <= 1.5x the in-process
decision (p50s of this run) and the service's CPU per request under 16 clients <= 0.37 ms (half of
the 0.742 ms measured on 2026-12-13).

    .venv/bin/python benchmarks/bench_service.py [--model PATH] [--requests 500] [--frames]
    .venv/bin/python benchmarks/bench_service.py --floor-only [--requests 500]   # the echo alone
"""

from __future__ import annotations

import argparse
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch
import zenoh

from pickgraph.clients.client import PickgraphClient
from pickgraph.policy import checkpoint
from pickgraph.policy.features import encode
from pickgraph.policy.inference import numpy_sage
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.policy.planner import Planner
from pickgraph.policy.rules import TaskState
from pickgraph.policy.scenarios import scenario
from pickgraph.policy.threads import configure_threads
from pickgraph.proto.messages import DecideOptions, DecideRequest, SceneGraph
from pickgraph.proto.transport import JSON_ENCODING, deadline_attachment
from pickgraph.service.convert import graph_of, scene_of
from pickgraph.service.settings import ServiceSettings
from pickgraph.service.zenoh_adapter import zenoh_config

REPO = Path(__file__).resolve().parents[1]
SCENE_FILE = REPO / "pickgraph" / "examples" / "stacks_18.json"
CPU_PER_REQUEST_TARGET_MS = 0.37
"""Half of the service's CPU per request under 16 clients on 2026-12-13 (0.742 ms), issue #11 item 9."""


def speed_reference_us() -> float:
    """Best of 7 rounds, the time of one small numpy call (0.8 us here on a quiet machine)."""
    ones, best = np.ones(3), float("inf")
    for _ in range(7):
        start = time.perf_counter()
        for _ in range(20_000):
            np.add(ones, 1.0)
        best = min(best, (time.perf_counter() - start) / 20_000)
    return best * 1e6


def percentiles(samples_s: list[float]) -> str:
    p50, p99 = np.percentile(np.asarray(samples_s) * 1e3, [50, 99])
    return f"p50 {p50:7.3f} ms   p99 {p99:7.3f} ms"


def p50_ms(samples_s: list[float]) -> float:
    return float(np.median(samples_s) * 1e3)


def timed(fn, repeats: int, warmup: int = 20) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def fresh_scene_decisions(planner: Planner, graph: SceneGraph, repeats: int) -> list[float]:
    """``decide`` timed on a new Scene each call (made outside the timing): the hot loop above
    decides one Scene object again and again, whose cached pairwise geometry carries over."""
    out = []
    for k in range(repeats + 20):
        scene = scene_of(graph)
        start = time.perf_counter()
        planner.decide(scene)
        if k >= 20:
            out.append(time.perf_counter() - start)
    return out


def model_file(path: Path | None, scratch: Path) -> tuple[Path | None, str]:
    if path is not None or checkpoint.default_model_exists():
        return path, "shipped default" if path is None else str(path)
    torch.manual_seed(0)
    untrained = scratch / "untrained.safetensors"
    checkpoint.save(untrained, TwoGNNPolicy(PolicyConfig(n_types=5)), {"note": "benchmark stand-in"})
    return untrained, "UNTRAINED stand-in (no default model shipped yet)"


FLOOR_FLEET = "bench-floor"


def echo_server(endpoint: str, reply_bytes: int, worker: bool) -> int:
    """The floor's service: a session opened as the service opens its own (``zenoh_config``), one
    queryable on the shared decide key, and a reply of ``reply_bytes`` to every query; from zenoh's
    callback, or (``worker``) from a Python thread that a queue feeds, as the service answers."""
    settings = ServiceSettings(listen=(endpoint,), fleet=FLOOR_FLEET)
    key, body, pending = settings.keys.shared("decide"), b"x" * reply_bytes, queue.Queue()

    def answer(query: zenoh.Query) -> None:
        query.payload.to_bytes()  # type: ignore[union-attr]  # the service copies the request out
        query.reply(key, body, encoding=zenoh.Encoding(JSON_ENCODING))
        query.drop()

    def work() -> None:
        while True:
            answer(pending.get())

    if worker:
        threading.Thread(target=work, daemon=True).start()
    with zenoh.open(zenoh_config(settings)) as session:
        queryable = session.declare_queryable(key, pending.put if worker else answer, complete=True)
        print("ready", flush=True)
        sys.stdin.read()  # until the benchmark closes our stdin
        queryable.undeclare()
    return 0


class EchoClient:
    """A session to the echo at ``endpoint``, opened as ``PickgraphClient`` opens its own, sending
    the query it sends."""

    def __init__(self, endpoint: str, request: bytes):
        self.session = zenoh.open(PickgraphClient._zenoh_config(None, [endpoint], None, None))
        self.key = ServiceSettings(fleet=FLOOR_FLEET).keys.shared("decide")
        self.request = request
        self.encoding, self.attachment = zenoh.Encoding(JSON_ENCODING), deadline_attachment(10.0)

    def one(self) -> None:
        for reply in self.session.get(
            self.key,
            payload=self.request,
            encoding=self.encoding,
            attachment=self.attachment,
            timeout=10.0,
            consolidation=zenoh.ConsolidationMode.NONE,
        ):
            assert reply.ok is not None, "the echo server did not answer"
            reply.ok.payload.to_bytes()


FLOOR_WAYS = {"zenoh's callback": False, "worker thread": True}
"""How the echo answers: from zenoh's callback thread, or from a Python worker fed by a queue."""


def bench_floor(request: bytes, reply_bytes: int, requests: int, block: int = 50) -> dict[str, list[float]]:
    """Round trips of a bare echo of ``request`` (``reply_bytes`` back), per way of answering; both
    echo servers run at once and take blocks of requests in turn, so that the load of a shared
    machine falls on both alike."""
    servers, clients = [], []
    try:
        for worker in FLOOR_WAYS.values():
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
            command = [sys.executable, __file__, "--echo-server", endpoint, "--echo-bytes", str(reply_bytes)]
            servers.append(
                subprocess.Popen(
                    command + (["--echo-worker"] if worker else []),
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    text=True,
                )
            )
            assert servers[-1].stdout is not None
            if servers[-1].stdout.readline().strip() != "ready":
                raise SystemExit("the echo server did not start")
            clients.append(EchoClient(endpoint, request))
        time.sleep(0.3)  # the queryables' declarations reach the sessions
        out: dict[str, list[float]] = {way: [] for way in FLOOR_WAYS}
        for _ in range(max(1, requests // block)):
            for way, client in zip(FLOOR_WAYS, clients, strict=True):
                out[way] += timed(client.one, block, 5)
        return out
    finally:
        for client in clients:
            client.session.close()
        for server in servers:
            assert server.stdin is not None
            server.stdin.close()
            server.wait(10)


def print_floor(floor: dict[str, list[float]], request: int, reply: int, in_process_ms: float | None) -> None:
    print(f"   the floor: a bare zenoh-python echo, {request} bytes in and {reply} out, same sessions")
    for way, samples in floor.items():
        line = f"     replied from {way:16s} {percentiles(samples)}"
        if in_process_ms is not None:
            ratio = (p50_ms(samples) + in_process_ms) / in_process_ms
            line += f" -> at best (floor + in-process) / in-process = {ratio:.2f}x"
        print(line)


class Server:
    """``pickgraph serve`` in a subprocess on a free loopback port."""

    def __init__(self, model: Path | None, guard: bool):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        command = [sys.executable, "-m", "pickgraph", "serve", "--listen", self.endpoint, "--fleet", "bench"]
        command += ["--model", str(model)] if model else []
        command += [] if guard else ["--no-guard"]
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert self.process.stdout is not None
        for line in self.process.stdout:
            if line.startswith("pickgraph serve: ready"):
                return
        raise SystemExit("pickgraph serve did not start")

    def cpu_s(self) -> float:
        """CPU seconds the service process has used so far (user + system)."""
        fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def cpu_by_thread(self) -> dict[str, float]:
        """CPU seconds so far per kind of thread: Python's (named ``python``), zenoh's (``rx``, ``tx``,
        ``net``, ``acc``...), their numbers dropped."""
        out: dict[str, float] = {}
        for task in Path(f"/proc/{self.process.pid}/task").iterdir():
            try:
                name = (task / "comm").read_text().strip().rstrip("0123456789-")
                fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:  # the thread ended meanwhile
                continue
            out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        return out

    def stop(self) -> None:
        self.process.terminate()
        self.process.wait(10)


def bench_throughput(
    endpoint: str, graphs: list[SceneGraph], clients: int, seconds: float
) -> tuple[float, float]:
    """Requests per second with ``clients`` threads, each with its own session and scene; mean batch size."""
    done = [0] * clients
    batch_sizes: list[int] = []
    stop = threading.Event()
    ready = threading.Barrier(clients + 1)

    def worker(k: int) -> None:
        graph = graphs[k % len(graphs)]
        with PickgraphClient(fleet="bench", connect=[endpoint], timeout=10.0) as client:
            client.decide(graph, scores=False)
            ready.wait()
            while not stop.is_set():
                reply = client.decide(graph, scores=False)
                done[k] += 1
                batch_sizes.append(reply.batch_size)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(clients)]
    for thread in threads:
        thread.start()
    ready.wait()
    start = time.perf_counter()
    time.sleep(seconds)
    stop.set()
    for thread in threads:
        thread.join()
    return sum(done) / (time.perf_counter() - start), float(np.mean(batch_sizes))


def pyg_policy(policy: TwoGNNPolicy):
    """GNN_obj rebuilt from torch_geometric's SAGEConv (mean aggregation, root weight), same weights."""
    from torch_geometric.nn import SAGEConv

    class PygClassifier(torch.nn.Module):
        def __init__(self, dense) -> None:
            super().__init__()
            self.convs = torch.nn.ModuleList()
            for layer in dense.convs:
                conv = SAGEConv(
                    layer.root.in_features, layer.root.out_features, aggr="mean", root_weight=True
                )
                # PyG: lin_l(mean of neighbours) + lin_r(x), bias on lin_l; ours: root(x) + neighbours(mean).
                conv.lin_l.weight.data.copy_(layer.neighbours.weight.data)
                conv.lin_l.bias.data.copy_(layer.root.bias.data)
                conv.lin_r.weight.data.copy_(layer.root.weight.data)
                self.convs.append(conv)
            self.readout = dense.readout

        def forward(self, x, edge_index):
            for conv in self.convs:
                x = torch.relu(conv(x, edge_index))
            return self.readout(x).squeeze(-1)

    return PygClassifier(policy.gnn_obj).eval()


def fully_connected(sizes: list[int]) -> torch.Tensor:
    """Edges of a batch of fully connected graphs (no self loops), PyG's disjoint-union layout."""
    edges, offset = [], 0
    for n in sizes:
        src, dst = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        keep = src != dst
        edges.append(np.stack([src[keep], dst[keep]]) + offset)
        offset += n
    return torch.from_numpy(np.concatenate(edges, axis=1)).long()


def bench_pyg(planner: Planner, features: np.ndarray, repeats: int) -> None:
    try:
        pyg = pyg_policy(planner.policy)
    except ImportError:
        print("4. PyG comparison skipped: pip install torch_geometric")
        return
    dense = planner.policy.gnn_obj
    served = numpy_sage(dense)  # what the planner runs
    print("4. GNN_obj forward, ours (dense torch; the planner's numpy) vs PyTorch Geometric SAGEConv")
    for batch in (1, 16):
        x_dense = torch.from_numpy(np.repeat(features[None], batch, axis=0))
        mask = torch.ones(x_dense.shape[:2])
        x_flat = x_dense.reshape(-1, x_dense.shape[-1])
        edge_index = fully_connected([len(features)] * batch)
        with torch.no_grad():
            ours_out = dense(x_dense, mask).reshape(-1)
            pyg_out = pyg(x_flat, edge_index)
            ours = timed(lambda x=x_dense, mask=mask: dense(x, mask), repeats)
            theirs = timed(lambda x=x_flat, edges=edge_index: pyg(x, edges), repeats)
        x_np, mask_np = x_dense.numpy(), mask.numpy()
        served_out = torch.from_numpy(served(x_np, mask_np)).reshape(-1)
        numpy_times = timed(lambda x=x_np, mask=mask_np: served(x, mask), repeats)
        diff = float(max((ours_out - pyg_out).abs().max(), (served_out - pyg_out).abs().max()))
        print(f"   batch {batch:2d}: ours {percentiles(ours)} | PyG {percentiles(theirs)}")
        print(f"             planner's numpy {percentiles(numpy_times)}")
        print(
            f"             PyG / ours p50 = {p50_ms(theirs) / p50_ms(ours):.2f}x, "
            f"PyG / planner's numpy p50 = {p50_ms(theirs) / p50_ms(numpy_times):.2f}x, "
            f"max |logit diff| = {diff:.1e}"
        )


def bench_frames() -> None:
    import cv2

    from pickgraph.proto.frames import FrameWriter, RgbdFrame, decode_frames
    from pickgraph.proto.messages import CameraInfo, Intrinsics, PerceiveRequest, Pose

    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:480, 0:640]
    colour = np.stack([120 + 20 * np.sin(xx / 50), 110 + 15 * np.cos(yy / 40), 100 + 0 * xx], -1)
    colour = colour + rng.normal(0, 3, colour.shape)
    depth = 800 + 0.2 * yy + rng.normal(0, 1.5, yy.shape)
    for _ in range(12):  # cubes: flat patches, a little nearer
        x, y = rng.integers(50, 560), rng.integers(50, 400)
        colour[y : y + 30, x : x + 30] = rng.integers(0, 255, 3)
        depth[y : y + 30, x : x + 30] -= 20
    colour, depth = np.clip(colour, 0, 255).astype(np.uint8), depth.astype(np.uint16)
    camera = CameraInfo(
        intrinsics=Intrinsics(fx=600, fy=600, cx=320, cy=240), pose=Pose(position=(0.5, 0, 0.8))
    )
    frame = RgbdFrame(colour, depth, camera)

    def raw_encode() -> bytes:
        writer = FrameWriter()
        return writer.encode(PerceiveRequest(frame=writer.add(frame)))

    payload = raw_encode()

    def raw_decode() -> None:
        message, frames = decode_frames(PerceiveRequest, payload)
        frames.frame(message.frame)

    print("5. 640x480 RGB-D frame codecs (medians)")
    enc, dec = timed(raw_encode, 20, 3), timed(raw_decode, 20, 3)
    size = len(payload) / 1e6
    print(f"   raw layout: encode {p50_ms(enc):6.2f} ms  decode {p50_ms(dec):6.3f} ms  {size:.2f} MB")
    bgr = cv2.cvtColor(colour, cv2.COLOR_RGB2BGR)
    for level in (1, 3):
        flags = [cv2.IMWRITE_PNG_COMPRESSION, level]
        parts = [cv2.imencode(".png", a, flags)[1] for a in (bgr, depth)]
        enc = timed(lambda flags=flags: [cv2.imencode(".png", a, flags) for a in (bgr, depth)], 10, 2)
        dec = timed(lambda parts=parts: [cv2.imdecode(p, cv2.IMREAD_UNCHANGED) for p in parts], 10, 2)
        size = sum(p.nbytes for p in parts) / 1e6
        print(
            f"   PNG level {level}: encode {p50_ms(enc):6.2f} ms  decode {p50_ms(dec):6.3f} ms  {size:.2f} MB"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", type=Path, help="model weights (default: the shipped model)")
    parser.add_argument("--requests", type=int, default=500, help="sequential requests per latency figure")
    parser.add_argument("--seconds", type=float, default=3.0, help="duration of each throughput run")
    parser.add_argument("--clients", type=int, default=16, help="concurrent clients (default %(default)s)")
    parser.add_argument("--no-guard", action="store_true", help="measure without the guard")
    parser.add_argument("--frames", action="store_true", help="also compare raw and PNG frame encoding")
    parser.add_argument("--floor-only", action="store_true", help="only the floor: the bare zenoh echo")
    parser.add_argument("--echo-server", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--echo-bytes", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--echo-worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo_server:
        return echo_server(args.echo_server, args.echo_bytes, args.echo_worker)
    configure_threads(1)
    guard = not args.no_guard
    graph = SceneGraph.model_validate_json(SCENE_FILE.read_bytes())
    request = DecideRequest(scene=graph, options=DecideOptions()).model_dump_json().encode()
    if args.floor_only:
        reply_bytes = 4096  # about a decision's reply with scores on stacks_18
        print_floor(bench_floor(request, reply_bytes, args.requests), len(request), reply_bytes, None)
        return 0

    with tempfile.TemporaryDirectory() as scratch:
        model, label = model_file(args.model, Path(scratch))
        planner = Planner.load(model, guard=guard)
        scene = scene_of(graph)
        table1 = scenario("table1", planner.n_types).points[0]
        rng = np.random.default_rng(0)
        tasks = [graph] + [graph_of(table1.draw(rng)) for _ in range(args.clients - 1)]
        print(
            f"model {planner.model_id} ({label}); guard {'on' if guard else 'off'}; scene {SCENE_FILE.name}"
        )
        print(f"{len(scene.objects)} objects + {len(scene.goals)} goals; torch threads 1\n")
        print(f"0. speed reference: one small numpy call {speed_reference_us():.2f} us (quiet machine: 0.8)")

        in_process = timed(lambda: planner.decide(scene), args.requests)
        print(f"1. in-process planner.decide        {percentiles(in_process)}")
        fresh = fresh_scene_decisions(planner, graph, args.requests)
        print(f"   the same, a new Scene each time    {percentiles(fresh)}", end="")
        print(" (as each request brings one: the scene's derived geometry is not reused)")
        scenes = [scene_of(g) for g in tasks]
        batched = timed(lambda: planner.decide_batch(scenes), max(20, args.requests // 10))
        ceiling = args.clients * p50_ms(in_process) / p50_ms(batched)
        print(f"   planner.decide_batch of {args.clients} tasks: p50 {p50_ms(batched):.3f} ms", end="")
        print(f" -> batching can at best make {args.clients} requests {ceiling:.2f}x cheaper than one by one")

        server = Server(model, guard)
        try:
            with PickgraphClient(fleet="bench", connect=[server.endpoint], timeout=10.0) as client:
                replies = []
                over_zenoh = timed(lambda: replies.append(client.decide(graph)), args.requests)
            served = replies[-args.requests :]
            inside = {
                name: float(np.median([getattr(r.timings_ms, name) for r in served]))
                for name in ("queue", "parse", "policy", "total")
            }
            zenoh_p50, zenoh_p99 = np.percentile(np.asarray(over_zenoh) * 1e3, [50, 99])
            overhead = p50_ms(over_zenoh) - p50_ms(in_process)
            print(f"2. through zenoh (loopback)         {percentiles(over_zenoh)}")
            print(f"   service overhead p50 = zenoh - in-process = {overhead:.3f} ms")
            print(
                f"   inside the service (p50s): queue {inside['queue']:.3f}, parse and checks "
                f"{inside['parse']:.3f}, policy {inside['policy']:.3f}, "
                f"arrival to reply {inside['total']:.3f} ms;"
                f" outside it (zenoh and the client) {p50_ms(over_zenoh) - inside['total']:.3f} ms"
            )
            one, one_batch = bench_throughput(server.endpoint, tasks, 1, args.seconds)
            cpu_before, threads_before = server.cpu_s(), server.cpu_by_thread()
            many, many_batch = bench_throughput(server.endpoint, tasks, args.clients, args.seconds)
            cpu_per_request_ms = (server.cpu_s() - cpu_before) / (many * args.seconds) * 1e3
            by_thread = {
                name: (cpu - threads_before.get(name, 0.0)) / (many * args.seconds) * 1e3
                for name, cpu in server.cpu_by_thread().items()
            }
            print(f"3. throughput: 1 client {one:7.0f} req/s (mean batch {one_batch:.1f}); ", end="")
            print(f"{args.clients} clients {many:7.0f} req/s (mean batch {many_batch:.1f})")
            print(f"   ratio {args.clients} clients / 1 client = {many / one:.2f}x")
            print(
                f"   service CPU per request under {args.clients} clients ~{cpu_per_request_ms:.3f} ms "
                f"(of which the batched planner {p50_ms(batched) / args.clients:.3f} ms); one client's "
                f"round trip {1e3 / one:.3f} ms: {args.clients} clients can at most be "
                f"{1e3 / one / cpu_per_request_ms:.2f}x one on a single service core"
            )
            shares = sorted(((ms, name) for name, ms in by_thread.items() if ms > 0.0005), reverse=True)
            print(
                "   the service's CPU per request by thread: "
                + ", ".join(f"{n} {ms:.3f}" for ms, n in shares)
            )
        finally:
            server.stop()
        reply_bytes = len(served[-1].model_dump_json().encode())
        floor = bench_floor(request, reply_bytes, args.requests)
        print("2b.", end="")
        print_floor(floor, len(request), reply_bytes, p50_ms(in_process))

        print("\ntargets:")
        zenoh_ratio = zenoh_p50 / p50_ms(in_process)
        floor_ms = p50_ms(floor["worker thread"])
        cpu_target = CPU_PER_REQUEST_TARGET_MS
        for what, value, target, at_most in (
            ("zenoh p50 <= 1 ms", zenoh_p50, 1.0, True),
            ("zenoh p99 <= 3 ms", zenoh_p99, 3.0, True),
            ("overhead p50 <= 0.5 ms", overhead, 0.5, True),
            ("zenoh / in-process <= 1.5x", zenoh_ratio, 1.5, True),
            (f"CPU/request <= {cpu_target} ms", cpu_per_request_ms, cpu_target, True),
            (f"{args.clients} clients >= 5x one", many / one, 5.0, False),
        ):
            verdict = "met" if (value <= target if at_most else value >= target) else "NOT met"
            print(f"   {what:28s} {value:7.3f}  (ratio to target {value / target:.2f})  {verdict}")
        decision_ms = p50_ms(in_process)
        best, room = (floor_ms + decision_ms) / decision_ms, 0.5 * decision_ms - floor_ms
        spent = zenoh_p50 - floor_ms - decision_ms
        print(
            f"   the floor for zenoh / in-process: (echo from a worker {floor_ms:.3f} + in-process "
            f"{decision_ms:.3f}) / in-process = {best:.2f}x; "
            + (
                f"1.5x leaves {room:.3f} ms beyond the floor for all else (the client's request and "
                f"reply parse, the service's parse, checks and reply, what the decision costs more "
                f"there than in a hot loop): this run spent {spent:.3f} ms on it"
                if room > 0
                else "1.5x is out of reach of any Python zenoh service with a worker thread here"
            )
        )
        print()

        features = encode(scene, TaskState.of(scene), planner.n_types)
        bench_pyg(planner, features, args.requests)
    if args.frames:
        bench_frames()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
