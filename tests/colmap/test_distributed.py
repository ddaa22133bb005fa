"""bclfilter.colmap on a local Ray cluster of 2 workers: same rows as in-process, a killed
worker loses and duplicates nothing. Starting the cluster and its worker processes takes tens
of seconds: marked slow."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

pytestmark = pytest.mark.slow

pycolmap = pytest.importorskip("pycolmap")
ray = pytest.importorskip("ray")

from bclfilter.colmap import verify_database  # noqa: E402
from tests.colmap.helpers import build_database, read_rows  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    # PYTHONPATH reaches the workers, so they import this checkout's bclfilter
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return build_database(tmp_path_factory.mktemp("colmap_ray"))[0]


def _copy(template, tmp_path, name):
    path = tmp_path / name
    shutil.copy(template, path)
    return path


def _same_rows(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key in a:
        assert int(a[key].config) == int(b[key].config)
        np.testing.assert_array_equal(a[key].inlier_matches, b[key].inlier_matches)


def test_two_workers_write_what_in_process_writes(cluster, template, tmp_path):
    local, dist = _copy(template, tmp_path, "local.db"), _copy(template, tmp_path, "ray.db")
    s0 = verify_database(local, threads=1, progress=False)  # workers use 1 thread each
    s2 = verify_database(dist, workers=2, batch_pairs=2, progress=False)
    assert s0["verified"] == s2["verified"] == 6 and s2["batches"] == 3
    _same_rows(read_rows(local), read_rows(dist))


def test_killed_worker_loses_and_duplicates_nothing(cluster, template, tmp_path):
    ref, dist = _copy(template, tmp_path, "ref.db"), _copy(template, tmp_path, "kill.db")
    marker = tmp_path / "killed.txt"
    verify_database(ref, threads=1, progress=False)
    s = verify_database(dist, workers=2, batch_pairs=2, progress=False,
                        _fault={"batch": 1, "marker": str(marker)})
    assert marker.exists(), "the fault hook did not fire: no worker was killed"
    assert "killed pid" in marker.read_text()
    pid = int(marker.read_text().split()[2])
    assert pid != os.getpid()  # a Ray worker died, not this process
    assert s["verified"] == 6 and s["batches"] == 3 and s["duplicates_dropped"] == 0
    rows = read_rows(dist)
    assert len(rows) == 6  # one row per pair: the retried batch is neither lost nor doubled
    _same_rows(read_rows(ref), rows)
