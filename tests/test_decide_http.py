"""The OpenAI-compatible HTTP backend against a small local fake server."""

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from dronesem.decide import output
from dronesem.decide.llm import prompt
from dronesem.decide.llm.base import BackendError, make_backend
from dronesem.decide.llm.http_backend import HttpBackend


class FakeOpenAI:
    """Answers POST /v1/chat/completions with ``self.content``; keeps each request."""

    def __init__(self, content='{"output":{"vx":0.1,"vy":0.4,"vz":0.0,"yaw":0.2}}', status=200, delay_s=0.0):
        self.content, self.status, self.delay_s = content, status, delay_s
        self.requests: list[dict] = []
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                fake.requests.append({"path": self.path, "body": body,
                                      "auth": self.headers.get("Authorization")})
                time.sleep(fake.delay_s)
                if fake.status != 200:
                    self.send_response(fake.status)
                    self.end_headers()
                    self.wfile.write(b'{"error": "model not found"}')
                    return
                payload = json.dumps({
                    "choices": [{"message": {"role": "assistant", "content": fake.content}}],
                    "usage": {"prompt_tokens": 321, "completion_tokens": 17},
                }).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

            def log_message(self, *a):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()


def test_request_and_answer(bus_config):
    with FakeOpenAI() as srv:
        bus_config["llm"].update(backend="http", http_url=srv.url, http_model="smollm2:135m",
                                 http_key="sekret", http_extra={"cache_prompt": True})
        b = make_backend(bus_config)
        assert isinstance(b, HttpBackend)
        b.load()
        r = b.decide('{"detections":[]}')
        assert output.parse(r.text, bus_config["limits"]).as_tuple() == (0.1, 0.4, 0.0, 0.2)
        assert (r.prompt_tokens, r.output_tokens) == (321, 17) and r.ms > 0
        req = srv.requests[0]
        assert req["path"] == "/v1/chat/completions"
        assert req["auth"] == "Bearer sekret"
        body = req["body"]
        assert body["model"] == "smollm2:135m" and body["cache_prompt"] is True
        assert body["temperature"] == 0.0 and body["max_tokens"] == bus_config["llm"]["max_tokens"]
        assert body["response_format"]["type"] == "json_schema"
        assert body["response_format"]["json_schema"]["schema"] == output.SCHEMA
        msgs = body["messages"]
        assert msgs[0] == {"role": "system", "content": prompt.system(bus_config["llm"]["input"])}  # static first: cacheable
        assert msgs[-1] == {"role": "user", "content": '{"detections":[]}'}


def test_no_key_no_auth_header(bus_config):
    with FakeOpenAI() as srv:
        HttpBackend(srv.url, "m").decide("{}")
        assert srv.requests[0]["auth"] is None


def test_server_error_is_a_backend_error():
    with FakeOpenAI(status=404) as srv:
        with pytest.raises(BackendError, match="HTTP 404"):
            HttpBackend(srv.url, "m").decide("{}")


def test_timeout_is_a_backend_error():
    with FakeOpenAI(delay_s=2.0) as srv:  # answers, but only after the 0.2 s timeout
        with pytest.raises(BackendError, match="cannot reach"):
            HttpBackend(srv.url, "m", timeout_s=0.2).decide("{}")


def test_nobody_listening_is_a_backend_error():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(BackendError, match="llm.http_url"):
        HttpBackend(f"http://127.0.0.1:{port}/v1", "m", timeout_s=0.5).decide("{}")


def test_garbage_answer_goes_to_the_parser():
    with FakeOpenAI(content="I think you should go left") as srv:
        r = HttpBackend(srv.url, "m").decide("{}")
        with pytest.raises(output.OutputError):
            output.parse(r.text, {"vxy": 0.5, "vz": 0.3, "yaw": 3.14})
