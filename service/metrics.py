"""Prometheus metrics of one instance: the text exposition format, over HTTP and on a zenoh key.

Requests per endpoint, errors per code, a latency histogram per endpoint, a batch-size histogram
and the model in use (``pickgraph_model_info``). ``--metrics-port`` serves them from a tiny HTTP
server thread; the ``<ns>/<fleet>/<instance>/metrics`` key answers the same text.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from pickgraph.proto.transport import METRICS_ENCODING
from pickgraph.service.stats import Histogram, Snapshot

log = logging.getLogger("pickgraph.service")


def _label(value: str) -> str:
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _histogram(name: str, histogram: Histogram, labels: str = "") -> list[str]:
    sep = "," if labels else ""
    lines = [f'{name}_bucket{{{labels}{sep}le="{le}"}} {count}' for le, count in histogram.cumulative()]
    suffix = f"{{{labels}}}" if labels else ""
    lines += [f"{name}_sum{suffix} {histogram.total!r}", f"{name}_count{suffix} {histogram.count}"]
    return lines


def render(snapshot: Snapshot, *, instance: str, fleet: str, model_id: str, uptime_s: float) -> str:
    """The metrics page (Prometheus text format 0.0.4)."""
    lines = [
        "# HELP pickgraph_requests_total Requests received, per endpoint.",
        "# TYPE pickgraph_requests_total counter",
        *(
            f'pickgraph_requests_total{{endpoint="{_label(e)}"}} {n}'
            for e, n in sorted(snapshot.requests.items())
        ),
        "# HELP pickgraph_errors_total Error replies, per error code.",
        "# TYPE pickgraph_errors_total counter",
        *(f'pickgraph_errors_total{{code="{_label(c)}"}} {n}' for c, n in sorted(snapshot.errors.items())),
        "# HELP pickgraph_request_duration_seconds From arrival to reply, per endpoint.",
        "# TYPE pickgraph_request_duration_seconds histogram",
    ]
    for endpoint, histogram in sorted(snapshot.latency.items()):
        lines += _histogram("pickgraph_request_duration_seconds", histogram, f'endpoint="{_label(endpoint)}"')
    lines += [
        "# HELP pickgraph_batch_size Decide requests answered by one forward pass.",
        "# TYPE pickgraph_batch_size histogram",
        *_histogram("pickgraph_batch_size", snapshot.batch_size),
        "# HELP pickgraph_model_info The model this instance serves (value always 1).",
        "# TYPE pickgraph_model_info gauge",
        f'pickgraph_model_info{{model_id="{_label(model_id)}",instance="{_label(instance)}",'
        f'fleet="{_label(fleet)}"}} 1',
        "# HELP pickgraph_uptime_seconds Seconds since the instance started.",
        "# TYPE pickgraph_uptime_seconds gauge",
        f"pickgraph_uptime_seconds {uptime_s:.3f}",
    ]
    return "\n".join(lines) + "\n"


class MetricsServer:
    """``GET /metrics`` (or ``/``) on ``host:port`` from a daemon thread; ``port`` 0 takes a free one."""

    def __init__(self, host: str, port: int, page: Callable[[], str]):
        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if self.path not in ("/", "/metrics"):
                    self.send_error(404, "metrics are at /metrics")
                    return
                body = page().encode()
                self.send_response(200)
                self.send_header("Content-Type", METRICS_ENCODING)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: object) -> None:
                log.debug("metrics: " + format, *args)

        self._server = ThreadingHTTPServer((host, port), Handler)
        self._server.daemon_threads = True
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="pickgraph-metrics", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
