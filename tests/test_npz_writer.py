"""wiros.npz.save_npz writes what np.savez writes (every member byte for byte), also when an array arrives in chunks."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from wiros.npz import StreamedArray, save_npz


def _members(path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {name: z.read(name) for name in z.namelist()}


def _arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    return {"csi": rng.normal(size=(7, 5)) + 1j * rng.normal(size=(7, 5)), "seq": np.arange(7, dtype=np.int64),
            "mac": np.array(["18:83:bf:65:70:9f"] * 7), "rssi": np.array([np.nan, -40.0] * 3 + [-41.0]),
            "valid": np.ones((7, 4), bool), "k": np.int64(3), "fortran": np.asfortranarray(np.ones((3, 4))),
            "objects": np.array([1, "a", None], dtype=object)}


def test_plain_arrays_match_np_savez_byte_for_byte(tmp_path):
    arrays = _arrays()
    np.savez(tmp_path / "ref.npz", **arrays)
    assert save_npz(tmp_path / "ours.npz", arrays) == tmp_path / "ours.npz"
    ours, ref = _members(tmp_path / "ours.npz"), _members(tmp_path / "ref.npz")
    assert list(ours) == list(ref) == [f"{k}.npy" for k in arrays]
    assert ours == ref


@pytest.mark.parametrize("chunk_rows", [1, 3, 7])
def test_streamed_array_matches_np_savez_of_the_whole_array(tmp_path, chunk_rows):
    csi = _arrays()["csi"]
    buffer = np.empty((chunk_rows, 5), complex)

    def chunks():  # one reused buffer, as PackedBatch.iter_csi does
        for start in range(0, 7, chunk_rows):
            part = buffer[:min(chunk_rows, 7 - start)]
            part[...] = csi[start:start + chunk_rows]
            yield part

    np.savez(tmp_path / "ref.npz", csi=csi, seq=np.arange(7))
    save_npz(tmp_path / "ours.npz", {"csi": StreamedArray((7, 5), np.dtype(complex), chunks()), "seq": np.arange(7)})
    assert _members(tmp_path / "ours.npz") == _members(tmp_path / "ref.npz")
    with np.load(tmp_path / "ours.npz") as z:
        assert np.array_equal(z["csi"], csi)


def test_suffix_is_appended_like_np_savez(tmp_path):
    assert save_npz(tmp_path / "out.dat", {"a": np.arange(3)}) == tmp_path / "out.dat.npz"
    assert (tmp_path / "out.dat.npz").is_file() and not (tmp_path / "out.dat").exists()


@pytest.mark.parametrize("chunks, problem", [
    ([np.zeros((2, 5), complex)], "hold 2 rows"),
    ([np.zeros((3, 5), complex)] * 2, "hold 6 rows"),
    ([np.zeros((3, 5), np.complex64)], "does not fit"),
    ([np.zeros((3, 4), complex)], "does not fit"),
    ([np.zeros((5, 3), complex).T], "does not fit"),                             # not C-contiguous
])
def test_streamed_chunks_that_do_not_fit_raise(tmp_path, chunks, problem):
    with pytest.raises(ValueError, match=problem):
        save_npz(tmp_path / "x.npz", {"csi": StreamedArray((3, 5), np.dtype(complex), chunks)})


def test_object_or_scalar_streams_are_refused(tmp_path):
    with pytest.raises(ValueError, match="plain dtypes"):
        save_npz(tmp_path / "x.npz", {"o": StreamedArray((1,), np.dtype(object), [np.array([None], object)])})
    with pytest.raises(ValueError, match="at least one axis"):
        save_npz(tmp_path / "y.npz", {"s": StreamedArray((), np.dtype(float), [np.float64(1.0)])})
