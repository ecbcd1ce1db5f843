"""Demonstration and weights files are checked from their .npy headers before anything is read:
zip bombs, forged shapes and pickles are refused fast and without allocating (synjax.data.demos)."""

from __future__ import annotations

import time
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from synjax.data import DemoFormatError, load_demonstrations
from synjax.data.demos import memory_bound, physical_memory, read_npz

MiB = 2**20


def _member(zf: zipfile.ZipFile, key: str, shape: tuple[int, ...], dtype, data_bytes: int) -> None:
    """Member `key.npy` with a header declaring `shape` of `dtype`, followed by `data_bytes`
    zero bytes, written 1 MiB at a time (a bomb never exists whole in memory here)."""
    header = {
        "descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
        "fortran_order": False,
        "shape": shape,
    }
    with zf.open(f"{key}.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        chunk = bytes(MiB)
        for start in range(0, data_bytes, MiB):
            f.write(chunk[: min(MiB, data_bytes - start)])


def _file(path: Path, shape: tuple[int, ...], data_bytes: int, dtype=np.float32) -> Path:
    """A demonstration file whose `obs` declares `shape` with `data_bytes` of data, its other
    arrays those of a valid one-episode file."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        _member(zf, "obs", shape, dtype, data_bytes)
        for key, value in {
            "act": np.zeros(2, np.int64),
            "rew": np.zeros(2, np.float32),
            "done": np.array([0, 1], np.int8),
            "episode": np.zeros(2, np.int32),
        }.items():
            with zf.open(f"{key}.npy", "w") as f:
                np.lib.format.write_array(f, value)
    return path


def _refused(path: Path, pattern: str, **kw) -> tuple[float, int]:
    """Load `path`, expecting a DemoFormatError matching `pattern`; the seconds it took and the
    peak of the memory allocated meanwhile (tracemalloc: numpy reports its arrays' buffers)."""
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(DemoFormatError, match=pattern) as info:
            load_demonstrations(path, **kw)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert str(info.value).startswith(f"{path}: ")
    return time.perf_counter() - t0, peak


def test_a_zip_bomb_is_refused_by_its_header_before_decompressing(tmp_path):
    """64 MiB of zeros deflate to 64 KiB; with a bound of 16 MiB the file is refused from the
    header alone: nothing near the declared size is allocated."""
    rows = 64 * MiB // 100  # (rows, 25) float32: 64 MiB
    path = _file(tmp_path / "bomb.npz", (rows, 25), rows * 100)
    assert path.stat().st_size < MiB
    seconds, peak = _refused(
        path,
        rf"'obs' declares shape \({rows}, 25\) of float32, 64\.0 MiB in memory, "
        r"above the bound of 16\.0 MiB for one file: refused before reading it",
        max_bytes=16 * MiB,
    )
    assert peak < MiB and seconds < 2.0
    # Within a bound the same file's header is accepted and its data read (a sound archive).
    with pytest.raises(DemoFormatError, match=r"'rew' has shape \(2,\), expected \(671088,\)"):
        load_demonstrations(path, max_bytes=128 * MiB)


@pytest.mark.parametrize("rows", [2_500_000_000_000, 1_879_048_192])  # 9 TiB, 7 GiB of float32
def test_a_forged_huge_shape_is_refused_without_allocating(tmp_path, rows):
    """A header declaring 2.5e12 rows (or 7 GiB, which the OS might even hand out) over 16 bytes
    of data is refused by the default bound or by the size the zip directory gives."""
    path = _file(tmp_path / "forged.npz", (rows,), 16)
    seconds, peak = _refused(path, rf"'obs' declares shape \({rows},\) of float32.*refused before")
    assert peak < MiB and seconds < 2.0
    if rows * 4 > memory_bound():
        with pytest.raises(DemoFormatError, match=r"1/8 of this machine's"):
            load_demonstrations(path)


def test_a_header_disagreeing_with_the_zip_directory_is_refused(tmp_path):
    path = _file(tmp_path / "short.npz", (1000, 25), 16)  # declares 97.7 KiB, holds 16 B
    _refused(
        path,
        r"'obs' declares shape \(1000, 25\) of float32 \(97\.7 KiB\) but the zip "
        r"directory gives it 16 B of data: a damaged or forged file",
    )


def test_the_default_bound_is_an_eighth_of_the_memory():
    assert memory_bound() == physical_memory() // 8
    assert 2**30 <= physical_memory() < 2**50


def test_pickled_objects_and_non_arrays_are_refused(tmp_path):
    path = tmp_path / "objects.npz"
    np.savez(path, obs=np.array([{"a": 1}, None], dtype=object))
    with pytest.raises(
        DemoFormatError,
        match=r"'obs' holds Python objects \(dtype object\), which are never unpickled",
    ):
        read_npz(path, str(path))
    text = tmp_path / "text.npz"
    with zipfile.ZipFile(text, "w") as zf:
        zf.writestr("obs.npy", b"not an array at all")
    with pytest.raises(
        DemoFormatError, match=r"text\.npz: cannot read 'obs' as an \.npz of \.npy arrays"
    ):
        read_npz(text, str(text))


def test_only_the_arrays_kept_are_read_and_required_keys_are_named(tmp_path):
    path = tmp_path / "some.npz"
    np.savez(path, a=np.arange(3), b=np.ones((2, 2)))
    assert list(read_npz(path, "f", keep=lambda k: k == "b")) == ["b"]
    with pytest.raises(
        DemoFormatError,
        match=r"^f: missing key 'c'; found keys \['a', 'b'\], required \['a', 'c'\]",
    ):
        read_npz(path, "f", required=("a", "c"))
