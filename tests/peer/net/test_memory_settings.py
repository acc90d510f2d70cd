"""The peer's malloc settings (peer.net.memory, NetworkConfig.malloc_*): big blocks freed by a
worker thread go back to the system instead of staying in its arena."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from peer.net import memory

SCRIPT = textwrap.dedent("""
    import sys, threading
    import numpy as np
    from peer.config import NetworkConfig
    from peer.net import memory
    if sys.argv[1] == "on":
        net = NetworkConfig()
        assert memory.configure(net.malloc_mmap_threshold, net.malloc_arena_max)
    def rss():
        for line in open("/proc/self/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    def work():
        for _ in range(3):  # a few rounds of 4 MB blocks, as a guidance step's distance blocks
            blocks = [np.ones((1 << 19,)) for _ in range(40)]  # 160 MB
            del blocks
    base = rss()
    t = threading.Thread(target=work)
    t.start()
    t.join()
    print(rss() - base)
""")


def _retained(mode: str) -> float:
    out = subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, timeout=60, check=True)
    return float(out.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc, /proc")
def test_freed_blocks_go_back_to_the_system():
    if memory._glibc() is None:
        pytest.skip("not glibc")
    assert _retained("on") < 16.0  # MB still resident after 160 MB were freed by a worker thread


def test_trim_is_safe_to_call():
    memory.trim()
    memory.trim()
