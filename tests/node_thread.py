"""A node run in a thread for a test: started on entry, stopped and joined on exit."""

from __future__ import annotations

import threading


class Running:
    def __init__(self, node, duration_s: float = 30.0, join_s: float = 10.0):
        self.node = node
        self.join_s = join_s
        # duration_s is a safety cap: a test that forgets to stop the node still ends.
        self.thread = threading.Thread(target=node.run, kwargs={"duration_s": duration_s},
                                       name=f"{node.name}-test", daemon=True)

    def __enter__(self):
        self.thread.start()
        return self.node

    def __exit__(self, *exc):
        self.node.stop()
        self.thread.join(self.join_s)
        assert not self.thread.is_alive(), f"{self.node.name} node did not stop"
