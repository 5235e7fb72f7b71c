"""The ``gui`` process: the window, its bus worker and its heartbeat."""

from __future__ import annotations

import logging
import os
import signal
import sys

log = logging.getLogger("dronesem.gui")


def display_problem() -> str | None:
    """Why no window can open here, or None."""
    if os.environ.get("QT_QPA_PLATFORM"):
        return None
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return ("no display (DISPLAY and WAYLAND_DISPLAY are unset): run it on a desktop, "
                "with ssh -X, or set QT_QPA_PLATFORM=offscreen")
    return None


def main(config: dict, screenshot: str | None = None, after_s: float = 10.0) -> int:
    """Run the window until closed or signalled; with ``screenshot``, save it
    as a PNG after ``after_s`` seconds of live data and quit."""
    why = display_problem()
    if why:
        print(f"dronesem gui: {why}", file=sys.stderr)
        return 2
    from PyQt6.QtCore import QTimer
    from PyQt6.QtWidgets import QApplication

    from ..bus import Publisher
    from .api_client import ApiClient, api_url
    from .window import MainWindow
    from .worker import BusWorker

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("dronesem")
    client = ApiClient(api_url(config), config["api"]["token"])
    health = Publisher("health", config)
    win = MainWindow(config, client, health_pub=health)
    if not config["api"]["token"]:
        win.api_status.setText("api.token is empty: restart, hover and land are refused by the API")
    worker = BusWorker(config)
    worker.batch.connect(win.on_batch)
    worker.failed.connect(lambda why: win.statusBar().showMessage(why))

    def quit_(signum, _frame):
        log.info("received %s, closing the window", signal.Signals(signum).name)
        app.quit()

    signal.signal(signal.SIGINT, quit_)
    signal.signal(signal.SIGTERM, quit_)
    tick = QTimer()  # lets Python run its signal handlers while Qt's loop waits
    tick.timeout.connect(lambda: None)
    tick.start(200)
    shot_ok = [True]
    if screenshot:
        def save():
            win.refresh()
            shot_ok[0] = win.grab().save(screenshot)
            print(f"screenshot {'saved to' if shot_ok[0] else 'could not be written to'} {screenshot}",
                  flush=True)
            app.quit()

        QTimer.singleShot(int(after_s * 1000), save)
    worker.start()
    win.show()
    try:
        rc = app.exec()
    finally:
        worker.stop()
        worker.wait(2000)
        client.close()
        health.close()
    return int(rc) if shot_ok[0] else 1
