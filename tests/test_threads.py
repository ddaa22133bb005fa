"""bclfilter.threads: the network's thread count follows the cores other processes leave free."""

import subprocess
import sys
import time

import pytest
import torch

from bclfilter import threads as th
from bclfilter.pipeline import PipelineConfig


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_fixed_count_is_used_and_restored(two_threads):
    with th.network_threads(1) as n:
        assert n == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2


def test_none_leaves_torch_alone(two_threads):
    with th.network_threads(None) as n:
        assert n == 2 and torch.get_num_threads() == 2


@pytest.mark.parametrize("free, expected", [(0, 1), (1, 1), (2, 2), (8, 2), (None, 2)])
def test_auto_caps_by_free_cores_never_above_the_callers_count(monkeypatch, two_threads, free,
                                                               expected):
    monkeypatch.setattr(th, "free_cpus", lambda: free)
    with th.network_threads("auto") as n:
        assert n == expected == torch.get_num_threads()
    assert torch.get_num_threads() == 2


def test_restored_when_the_body_raises(monkeypatch, two_threads):
    monkeypatch.setattr(th, "free_cpus", lambda: 1)
    with pytest.raises(RuntimeError), th.network_threads("auto"):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == 2


def test_free_cpus_counts_other_processes_runnable_tasks(monkeypatch):
    monkeypatch.setattr(th, "_usable_cpus", lambda: 4)
    monkeypatch.setattr(th, "_own_running_threads", lambda: 1)
    real_read = th.Path.read_text

    def fake(self, *a, **k):
        if str(self) == "/proc/loadavg":
            return "1.00 0.50 0.25 3/200 12345\n"  # 3 runnable, one of them us
        return real_read(self, *a, **k)

    monkeypatch.setattr(th.Path, "read_text", fake)
    assert th.free_cpus() == 2


def test_free_cpus_is_none_without_proc(monkeypatch):
    def missing(self, *a, **k):
        raise FileNotFoundError(str(self))

    monkeypatch.setattr(th.Path, "read_text", missing)
    assert th.free_cpus() is None
    assert th.resolve_threads("auto") == torch.get_num_threads()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_busy_process_takes_a_core():
    idle = th.free_cpus()
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        seen = min(th.free_cpus() for _ in range(20))
    finally:
        busy.kill()
        busy.wait()
    assert seen <= max(idle - 1, 0)


@pytest.mark.parametrize("bad", [0, -1, 1.5, "two", True])
def test_config_rejects_bad_thread_policies(bad):
    with pytest.raises(ValueError, match="threads"):
        PipelineConfig(threads=bad)


def test_config_default_is_auto():
    assert PipelineConfig().threads == "auto"
    assert PipelineConfig(threads=3).threads == 3
