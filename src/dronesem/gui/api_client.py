"""Calls of the status API from the GUI, off the UI thread."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor

from PyQt6.QtCore import QObject, pyqtSignal

from .. import endpoints


def api_url(config: dict) -> str:
    if config["gui"]["api_url"]:
        return config["gui"]["api_url"].rstrip("/")
    host = config["api"]["host"]
    if host in ("0.0.0.0", "::", ""):  # bound everywhere: reach it on loopback
        host = "127.0.0.1"
    host = f"[{host}]" if ":" in host else host
    return f"http://{host}:{endpoints.api_port(config)}"


class ApiClient(QObject):
    """``post(path)`` returns at once; ``finished(path, status, body)`` comes
    later on the UI thread (status 0: no answer, body the reason)."""

    finished = pyqtSignal(str, int, object)

    def __init__(self, base_url: str, token: str, timeout_s: float = 3.0, parent=None):
        super().__init__(parent)
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.timeout_s = timeout_s
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="gui-api")
        self.calls: list[str] = []

    def post(self, path: str) -> None:
        self.calls.append(path)
        self._pool.submit(self._call, "POST", path)

    def _call(self, method: str, path: str) -> None:
        req = urllib.request.Request(self.base_url + path, method=method, data=b"")
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as r:
                status, raw = r.status, r.read()
        except urllib.error.HTTPError as e:
            status, raw = e.code, e.read()
        except (OSError, ValueError) as e:
            self.finished.emit(path, 0, f"API not reachable at {self.base_url}: {e}")
            return
        try:
            body = json.loads(raw)
        except ValueError:
            body = raw.decode(errors="replace")
        self.finished.emit(path, status, body)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
