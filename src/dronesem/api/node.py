"""The ``api`` process: the bus cache and the Flask app, served by werkzeug in
a thread while the Node loop sends heartbeats (a dead server thread stops the
loop, so the supervisor sees the exit and restarts it)."""

from __future__ import annotations

import logging
import secrets
import sys
import threading

from werkzeug.serving import make_server

from .. import endpoints
from ..node import Node
from .app import ApiConfigError, ControlSender, check_bind, create_app
from .state import BusState


class ApiNode(Node):
    name = "api"
    rate_hz = None  # step waits on the stop event itself

    def __init__(self, config: dict, *, state: BusState | None = None,
                 control: ControlSender | None = None, **kw):
        check_bind(config)
        super().__init__(config, **kw)
        self.cfg = config["api"]
        self.token = self.cfg["token"]
        self.token_generated = False
        if not self.token:
            self.token = secrets.token_urlsafe(16)
            self.token_generated = True
        self.state = state
        self.control = control
        self.server = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = self.cfg["host"]
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.server.server_port}" if self.server else ""

    def setup(self) -> None:
        if self.state is None:
            self.state = BusState(
                self.config, self.state_topics(), self.ctx, self.cfg["latency_samples"], self.cfg["latency_window_s"]
            ).start()
        if self.control is None:
            self.control = ControlSender(self.config)
        app = create_app(self.state, self.config, self.control, token=self.token)
        # One log line per request would flood the run's log under a polling dashboard.
        logging.getLogger("werkzeug").setLevel(logging.WARNING)
        try:
            port = endpoints.api_port(self.config)  # api.port + bus.port_offset
            self.server = make_server(self.cfg["host"], port, app, threaded=True)
        except OSError as e:
            raise OSError(
                f"cannot serve the API on {self.cfg['host']}:{port}: {e.strerror or e}; "
                "another program uses the port (is dronesem already running?) or set api.port or bus.port_offset"
            ) from None
        self._thread = threading.Thread(target=self.server.serve_forever, name="api-http", daemon=True)
        self._thread.start()
        self.info["url"] = self.url
        self.info["token"] = "generated" if self.token_generated else "config"
        if self.token_generated:
            # Printed, never put in health: heartbeats are readable by anyone on the bus.
            print(f"API token (mutating routes): {self.token}", flush=True)
        self.log.info("API on %s/api/status", self.url)

    def state_topics(self) -> list[str]:
        from ..topics import TOPICS

        skip = set(self.cfg["exclude_topics"])
        return [t for t in TOPICS if t not in skip]

    def step(self) -> None:
        self._stop.wait(0.2)
        if self._thread is not None and not self._thread.is_alive():
            self.log.error("API server thread stopped; exiting so the supervisor restarts it")
            self.stop()
        if self.state is not None and self.state.error:
            self.info["bus_error"] = self.state.error

    def teardown(self) -> None:
        if self.server is not None:
            self.server.shutdown()
            self.server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.state is not None:
            self.state.stop()
        if self.control is not None:
            self.control.close()


def main(config: dict) -> int:
    try:
        node = ApiNode(config)
    except ApiConfigError as e:
        print(f"dronesem api: {e}", file=sys.stderr)
        return 2
    return node.run()
