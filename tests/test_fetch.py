"""`shine data fetch` from a file:// mirror: byte-exact, atomic, nothing left on failure."""

import shutil

import pytest

from shine_train import eth_ucy, fetch
from shine_train.eth_ucy import DataError


def test_fetch_from_file_mirror_is_byte_exact(data_dir, tmp_path):
    dest = tmp_path / "new" / "eth_ucy"
    status = fetch.fetch(dest, data_dir.as_uri(), show_progress=False)
    assert set(status.values()) == {"downloaded"}
    for name in eth_ucy.FILES:
        assert (dest / name).read_bytes() == (data_dir / name).read_bytes()
    assert sorted(p.name for p in dest.iterdir()) == sorted(eth_ucy.FILES)
    # Everything present and valid: nothing is downloaded again (a dead mirror is fine).
    assert set(fetch.fetch(dest, "file:///nonexistent", show_progress=False).values()) == {"kept"}


@pytest.fixture
def mirror(data_dir, tmp_path):
    m = tmp_path / "mirror"
    shutil.copytree(data_dir, m)
    return m


def test_corrupt_download_leaves_nothing_behind(mirror, tmp_path):
    (mirror / "students001.txt").write_bytes(b"0\t1\t2\t3\n")
    dest = tmp_path / "dest"
    with pytest.raises(DataError, match="students001.txt: checksum mismatch after download"):
        fetch.fetch(dest, mirror.as_uri(), show_progress=False)
    assert not dest.exists()


def test_missing_file_on_mirror_leaves_existing_directory_untouched(mirror, tmp_path):
    (mirror / "uni_examples.txt").unlink()
    dest = tmp_path / "dest"
    dest.mkdir()
    (dest / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="uni_examples.txt: download from .* failed"):
        fetch.fetch(dest, mirror.as_uri(), show_progress=False)
    assert [p.name for p in dest.iterdir()] == ["notes.txt"]


def test_interrupted_download_leaves_nothing_behind(mirror, tmp_path, monkeypatch):
    real = fetch._download
    calls = []

    def flaky(url, target, timeout, progress):
        calls.append(url)
        if len(calls) == 3:
            target.write_bytes(b"partial")
            raise KeyboardInterrupt
        return real(url, target, timeout, progress)

    monkeypatch.setattr(fetch, "_download", flaky)
    dest = tmp_path / "dest"
    with pytest.raises(KeyboardInterrupt):
        fetch.fetch(dest, mirror.as_uri(), show_progress=False)
    assert not dest.exists()


def test_repairs_a_single_bad_file(data_dir, mirror, tmp_path):
    dest = tmp_path / "dest"
    shutil.copytree(data_dir, dest)
    (dest / "biwi_eth.txt").write_text("garbage")
    status = fetch.fetch(dest, mirror.as_uri(), show_progress=False)
    assert status["biwi_eth.txt"] == "downloaded"
    assert sum(v == "kept" for v in status.values()) == 7
    assert eth_ucy.check(dest)[0] == []
