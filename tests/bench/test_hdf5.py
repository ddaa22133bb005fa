"""bclfilter.bench.hdf5: PairRecord, the OANet HDF5 layout (read and write), OANetDataset."""

import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bclfilter.bench.hdf5 import (
    OPTIONAL_GROUPS,
    REQUIRED_GROUPS,
    OANetDataset,
    OANetLayoutError,
    PairRecord,
    count_pairs,
    read_pairs,
    write_pairs,
)
from tests.helpers import random_rotation

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def h5py():
    return pytest.importorskip("h5py")


def make_record(n, seed, full=True):
    rng = np.random.default_rng(seed)
    t = rng.normal(size=3)
    kwargs = {
        "xs": rng.normal(size=(n, 4)),
        "ys": np.abs(rng.normal(size=n)) * 1e-3,
        "R": random_rotation(rng),
        "t": t / np.linalg.norm(t),
    }
    if full:
        kwargs.update(
            ratios=rng.uniform(0.3, 1.0, size=n),
            mutuals=(rng.uniform(size=n) > 0.5).astype(np.float64),
            cx1=1.5,
            cy1=-2.25,
            cx2=0.5,
            cy2=3.0,
            f1=np.array([500.0, 501.0]),
            f2=np.array([640.5, 640.25]),
        )
    return PairRecord(**kwargs)


ARRAY_FIELDS = ("xs", "ys", "R", "t", "ratios", "mutuals", "f1", "f2")
SCALAR_FIELDS = ("cx1", "cy1", "cx2", "cy2")


def assert_records_equal(a, b):
    for name in ARRAY_FIELDS:
        va, vb = getattr(a, name), getattr(b, name)
        if va is None or vb is None:
            assert va is None and vb is None, name
        else:
            assert vb.dtype == np.float32, name
            assert va.shape == vb.shape, name
            np.testing.assert_array_equal(va, vb, err_msg=name)
    for name in SCALAR_FIELDS:
        assert getattr(a, name) == getattr(b, name), name


# --------------------------------------------------------------------------- PairRecord


def test_record_normalizes_on_disk_shapes_to_float32():
    n = 5
    rec = PairRecord(
        xs=np.zeros((1, n, 4)),
        ys=np.zeros((n, 1)),
        R=np.eye(3),
        t=np.ones((3, 1)),
        ratios=np.zeros((n, 1)),
        f1=np.ones((1, 2)),
        cx1=np.array([2.0]),
    )
    assert rec.xs.shape == (n, 4) and rec.ys.shape == (n,) and rec.t.shape == (3,)
    assert rec.ratios.shape == (n,) and rec.f1.shape == (2,) and rec.cx1 == 2.0
    assert all(getattr(rec, k).dtype == np.float32 for k in ("xs", "ys", "R", "t", "ratios"))
    assert rec.num_points == n and rec.mutuals is None and rec.f2 is None
    assert set(rec.to_dict()) == {
        "xs", "ys", "R", "t", "ratios", "mutuals", "cx1", "cy1", "cx2", "cy2", "f1", "f2"
    }


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"xs": np.zeros((5, 3))}, r"xs: expected shape \(N, 4\).*got \(5, 3\)"),
        ({"ys": np.zeros(4)}, r"ys: expected shape \(5,\).*got \(4,\)"),
        ({"ys": np.zeros((5, 2))}, r"ys: expected.*got \(5, 2\)"),
        ({"R": np.eye(4)}, r"R: expected shape \(3, 3\), got \(4, 4\)"),
        ({"t": np.zeros(2)}, r"t: expected shape \(3,\).*got \(2,\)"),
        ({"mutuals": np.zeros(6)}, r"mutuals: expected shape \(5,\).*got \(6,\)"),
        ({"f1": np.zeros(3)}, r"f1: expected shape \(2,\).*got \(3,\)"),
        ({"cx2": np.zeros(2)}, r"cx2: expected a scalar.*got \(2,\)"),
    ],
)
def test_record_rejects_bad_shapes(kwargs, match):
    base = {"xs": np.zeros((5, 4)), "ys": np.zeros(5), "R": np.eye(3), "t": np.zeros(3)}
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        PairRecord(**base)


# --------------------------------------------------------------------------- round trip


def test_round_trip_three_pairs_of_different_n(tmp_path, h5py):
    records = [make_record(n, seed) for seed, n in enumerate((7, 0, 13))]
    path = tmp_path / "mine-sift-2000-test.hdf5"
    assert write_pairs(path, records) == 3
    assert count_pairs(path) == 3
    back = read_pairs(path)
    assert len(back) == 3
    for a, b in zip(records, back):
        assert_records_equal(a, b)
    # indices, order and negative indices
    picked = read_pairs(str(path), indices=[2, 0, -1])
    assert [r.num_points for r in picked] == [13, 7, 13]
    assert read_pairs(path, indices=[]) == []


def test_written_file_has_exactly_the_oanet_layout(tmp_path, h5py):
    ns = (7, 1, 13)
    path = tmp_path / "layout.hdf5"
    write_pairs(path, [make_record(n, seed) for seed, n in enumerate(ns)])
    expected = {
        "xs": lambda n: (1, n, 4),
        "ys": lambda n: (n, 1),
        "Rs": lambda n: (3, 3),
        "ts": lambda n: (3, 1),
        "ratios": lambda n: (n,),
        "mutuals": lambda n: (n,),
        "cx1s": lambda n: (1,),
        "cy1s": lambda n: (1,),
        "cx2s": lambda n: (1,),
        "cy2s": lambda n: (1,),
        "f1s": lambda n: (1, 2),
        "f2s": lambda n: (1, 2),
    }
    with h5py.File(path, "r") as f:
        assert set(f.keys()) == set(expected) == set(REQUIRED_GROUPS) | set(OPTIONAL_GROUPS)
        assert not f.attrs.keys()  # nothing beyond the public layout
        for group, shape_of in expected.items():
            assert isinstance(f[group], h5py.Group), group
            assert sorted(f[group].keys()) == ["0", "1", "2"], group
            for i, n in enumerate(ns):
                ds = f[group][str(i)]
                assert ds.shape == shape_of(n), (group, i)
                assert ds.dtype == np.float32, (group, i)
        np.testing.assert_allclose(f["cx1s"]["0"][()], [1.5])
        np.testing.assert_allclose(f["f2s"]["2"][()], [[640.5, 640.25]])
    assert not [p for p in os.listdir(tmp_path) if p != "layout.hdf5"]  # no temp file left


def test_write_without_optional_fields_omits_their_groups(tmp_path, h5py):
    path = tmp_path / "minimal.hdf5"
    write_pairs(path, (make_record(n, n, full=False) for n in (3, 4)))
    with h5py.File(path, "r") as f:
        assert set(f.keys()) == set(REQUIRED_GROUPS)
    back = read_pairs(path)
    assert all(getattr(r, k) is None for r in back for k in ("ratios", "mutuals", "cx1", "f1"))


def test_write_mixed_optional_fields_raises_and_keeps_old_file(tmp_path, h5py):
    path = tmp_path / "out.hdf5"
    write_pairs(path, [make_record(3, 0)])
    with pytest.raises(ValueError, match=r"records\[1\]\.ratios is None.*records\[0\]\.ratios"):
        write_pairs(path, [make_record(4, 1), make_record(5, 2, full=False)])
    assert count_pairs(path) == 1  # the previous file is untouched
    assert os.listdir(tmp_path) == ["out.hdf5"]
    with pytest.raises(TypeError, match="PairRecord"):
        write_pairs(path, [{"xs": np.zeros((1, 4))}])


def test_write_empty_set(tmp_path, h5py):
    path = tmp_path / "empty.hdf5"
    assert write_pairs(path, []) == 0
    assert count_pairs(path) == 0
    assert read_pairs(path) == []
    assert len(OANetDataset(path)) == 0


# --------------------------------------------------------------------------- raw public layout


def write_raw_oanet(path, h5py, ns, seed=0, ys_shape="column", with_ratios=False):
    """A file laid out the way the OANet dump scripts write it, with raw h5py only."""
    rng = np.random.default_rng(seed)
    data = []
    with h5py.File(path, "w") as f:
        groups = {g: f.create_group(g) for g in ("xs", "ys", "Rs", "ts", "mutuals")}
        if with_ratios:
            groups["ratios"] = f.create_group("ratios")
        for i, n in enumerate(ns):
            xs = rng.normal(size=(1, n, 4))  # float64 on purpose: cast on reading
            ys = np.abs(rng.normal(size=(n, 1))).astype(np.float32)
            R = random_rotation(rng).astype(np.float32)
            t = rng.normal(size=(3, 1)).astype(np.float32)
            mutuals = (rng.uniform(size=(n, 1)) > 0.5).astype(np.float32)
            groups["xs"].create_dataset(str(i), data=xs)
            groups["ys"].create_dataset(str(i), data=ys if ys_shape == "column" else ys[:, 0])
            groups["Rs"].create_dataset(str(i), data=R)
            groups["ts"].create_dataset(str(i), data=t)
            groups["mutuals"].create_dataset(str(i), data=mutuals)
            if with_ratios:
                groups["ratios"].create_dataset(str(i), data=rng.uniform(size=(n, 1)))
            data.append((xs, ys, R, t, mutuals))
    return data


@pytest.mark.parametrize("ys_shape", ["column", "flat"])
def test_reads_hand_written_public_layout(tmp_path, h5py, ys_shape):
    path = tmp_path / "yfcc-sift-2000-test.hdf5"
    data = write_raw_oanet(path, h5py, ns=(6, 9), ys_shape=ys_shape)
    assert count_pairs(path) == 2
    recs = read_pairs(path)
    for rec, (xs, ys, R, t, mutuals) in zip(recs, data):
        assert rec.xs.shape == (xs.shape[1], 4) and rec.xs.dtype == np.float32
        np.testing.assert_array_equal(rec.xs, xs[0].astype(np.float32))
        np.testing.assert_array_equal(rec.ys, ys[:, 0])
        np.testing.assert_array_equal(rec.R, R)
        np.testing.assert_array_equal(rec.t, t[:, 0])
        np.testing.assert_array_equal(rec.mutuals, mutuals[:, 0])
        assert rec.ys.shape == (xs.shape[1],) and rec.mutuals.shape == (xs.shape[1],)
        assert rec.ratios is None and rec.cx1 is None and rec.f1 is None and rec.f2 is None


def test_reads_ratios_stored_as_column(tmp_path, h5py):
    path = tmp_path / "r.hdf5"
    write_raw_oanet(path, h5py, ns=(4,), with_ratios=True)
    (rec,) = read_pairs(path)
    assert rec.ratios.shape == (4,) and rec.ratios.dtype == np.float32


@pytest.mark.parametrize("group", REQUIRED_GROUPS)
def test_missing_required_group_names_it(tmp_path, h5py, group):
    path = tmp_path / "broken.hdf5"
    write_raw_oanet(path, h5py, ns=(3,))
    with h5py.File(path, "a") as f:
        del f[group]
    for call in (count_pairs, read_pairs, OANetDataset):
        with pytest.raises(OANetLayoutError, match=rf"required group\(s\) \['{group}'\] missing"):
            call(path)


def test_missing_pair_in_required_group_names_it(tmp_path, h5py):
    path = tmp_path / "short.hdf5"
    write_raw_oanet(path, h5py, ns=(3, 4))
    with h5py.File(path, "a") as f:
        del f["Rs"]["1"]
    assert read_pairs(path, indices=[0])[0].num_points == 3
    with pytest.raises(OANetLayoutError, match=r"pair 1 missing from required group 'Rs'"):
        read_pairs(path)


def test_bad_shape_on_disk_is_a_layout_error(tmp_path, h5py):
    path = tmp_path / "bad.hdf5"
    write_raw_oanet(path, h5py, ns=(3,))
    with h5py.File(path, "a") as f:
        del f["ys"]["0"]
        f["ys"].create_dataset("0", data=np.zeros((5, 1), np.float32))
    with pytest.raises(OANetLayoutError, match=r"pair 0: ys: expected shape \(3,\)"):
        read_pairs(path)


def test_index_out_of_range_raises_index_error(tmp_path, h5py):
    path = tmp_path / "two.hdf5"
    write_pairs(path, [make_record(3, 0), make_record(4, 1)])
    with pytest.raises(IndexError, match="index 2 out of range.*2 pairs"):
        read_pairs(path, indices=[0, 2])
    with pytest.raises(IndexError):
        read_pairs(path, indices=[-3])
    ds = OANetDataset(path)
    with pytest.raises(IndexError, match="index 5 out of range"):
        ds[5]
    with pytest.raises(TypeError, match="integer"):
        ds["0"]
    assert ds[-1].num_points == 4 and ds[np.int64(0)].num_points == 3


# --------------------------------------------------------------------------- OANetDataset


def test_dataset_is_lazy_and_picklable(tmp_path, h5py):
    path = tmp_path / "ds.hdf5"
    records = [make_record(n, seed) for seed, n in enumerate((5, 8, 2))]
    write_pairs(path, records)
    ds = OANetDataset(path)
    assert len(ds) == 3 and ds._file is None  # not held open after counting
    for i, rec in enumerate(records):
        assert_records_equal(rec, ds[i])
    assert ds._file is not None
    clone = pickle.loads(pickle.dumps(ds))  # what DataLoader workers do with spawn
    assert clone._file is None and len(clone) == 3
    assert_records_equal(records[1], clone[1])
    ds.close()
    clone.close()
    assert ds._file is None
    assert_records_equal(records[2], ds[2])  # reopens on demand
    ds.close()


def test_dataset_transform_and_context_manager(tmp_path, h5py):
    path = tmp_path / "ds.hdf5"
    write_pairs(path, [make_record(5, 0), make_record(8, 1)])
    with OANetDataset(path, transform=lambda r: r.num_points) as ds:
        assert [ds[i] for i in range(len(ds))] == [5, 8]
    assert ds._file is None
    assert "num_pairs=2" in repr(ds)


def _xs_sum(record):
    return float(record.xs.sum())


def test_dataset_works_in_forked_dataloader_workers(tmp_path, h5py):
    torch = pytest.importorskip("torch")
    path = tmp_path / "ds.hdf5"
    write_pairs(path, [make_record(n, n) for n in (3, 4, 5, 6)])
    ds = OANetDataset(path, transform=_xs_sum)
    ds[0]  # open a handle in the parent first: forked workers must not reuse it
    loader = torch.utils.data.DataLoader(
        ds, batch_size=None, num_workers=2, multiprocessing_context="fork"
    )
    got = sorted(loader)
    want = sorted(float(r.xs.sum()) for r in read_pairs(path))
    np.testing.assert_allclose(got, want, rtol=1e-6)
    ds.close()


# --------------------------------------------------------------------------- h5py optional


def test_without_h5py_reading_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "h5py", None)  # import h5py -> ImportError
    with pytest.raises(ImportError, match=r"h5py.*pip install bclfilter\[data\]"):
        count_pairs(tmp_path / "whatever.hdf5")
    with pytest.raises(ImportError, match="h5py"):
        write_pairs(tmp_path / "out.hdf5", [make_record(3, 0)])


@pytest.mark.slow
def test_module_imports_without_h5py_and_names_the_extra(tmp_path):
    """A fresh interpreter without h5py imports bclfilter.bench.hdf5 (a subprocess: about
    3 s of imports)."""
    code = textwrap.dedent(
        """
        import sys
        sys.modules["h5py"] = None  # make `import h5py` fail
        from bclfilter.bench import hdf5
        try:
            hdf5.count_pairs("whatever.hdf5")
        except ImportError as exc:
            assert "pip install bclfilter[data]" in str(exc), str(exc)
            assert "h5py" in str(exc)
            print("OK")
        """
    )
    env = os.environ.copy()
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH")]))
    res = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "OK"
