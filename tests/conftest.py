import itertools
import os
import random

import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("YOLO_AUTOINSTALL", "0")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

from dronesem.config import load_config  # noqa: E402

# Each test gets its own block of 100 ports (every topic is 5550..5580 + offset),
# so tests and a running system never share a socket. Ports stay below 32768,
# where Linux's ephemeral ports (the local ends of connections) begin.
_SLOTS = 250  # offsets 1000 .. 25900
_slot = itertools.count(random.Random(os.getpid()).randrange(_SLOTS))


@pytest.fixture
def bus_config(tmp_path_factory, monkeypatch):
    """The default config with a port offset of its own and a run folder under tmp."""
    offset = 1000 + (next(_slot) % _SLOTS) * 100
    run_dir = tmp_path_factory.mktemp("run")
    monkeypatch.setenv("YOLO_CONFIG_DIR", str(run_dir / "ultralytics"))
    return load_config(overrides=[f"bus.port_offset={offset}", f"run.dir={run_dir}",
                                  f"llm.cache_dir={run_dir / 'cache' / 'llm'}"])
