"""ETH/UCY loader, checks and splits on the real files."""

import shutil

import numpy as np
import pytest

from shine_train import eth_ucy
from shine_train.eth_ucy import DataError


def test_parses_all_eight_files_with_row_counts_equal_line_counts(data_dir):
    for name in eth_ucy.FILES:
        lines = sum(1 for _ in open(data_dir / name))
        rec = eth_ucy.load_recording(name, data_dir)
        assert rec.n_rows == lines == int(rec.present.sum())
        assert rec.positions.shape == (rec.n_frames, rec.n_tracks, 2)
        assert np.all(rec.positions[~rec.present] == 0)


def test_scene_sizes(data_dir):
    summary = eth_ucy.scene_summary(data_dir)
    assert set(summary) == {"eth", "hotel", "univ", "zara1", "zara2", "extra"}
    assert summary["univ"]["rows"] == 21813 + 17953
    assert summary["eth"]["tracks"] == 360


def test_positions_match_raw_rows(data_dir):
    rec = eth_ucy.load_recording("biwi_eth.txt", data_dir)
    first = open(data_dir / "biwi_eth.txt").readline().split()
    t = int(float(first[0])) // 10 - rec.frames[0]
    p = int(np.searchsorted(rec.track_ids, int(float(first[1]))))
    assert rec.present[t, p]
    np.testing.assert_allclose(rec.positions[t, p], [float(first[2]), float(first[3])], atol=1e-5)


def test_check_passes_on_real_data(data_dir):
    problems, counts = eth_ucy.check(data_dir)
    assert problems == []
    assert sum(counts.values()) == 74428


@pytest.fixture
def copy_dir(data_dir, tmp_path):
    for name in eth_ucy.FILES:
        shutil.copy(data_dir / name, tmp_path / name)
    return tmp_path


def test_malformed_line_is_reported_with_file_and_line(copy_dir):
    path = copy_dir / "biwi_hotel.txt"
    lines = path.read_text().splitlines(keepends=True)
    lines[41] = "120\t7.0\tnot-a-number\t1.0\n"
    path.write_text("".join(lines))
    problems, _ = eth_ucy.check(copy_dir)
    assert any(p.startswith("biwi_hotel.txt:42: not a number") for p in problems)
    assert any(p.startswith("biwi_hotel.txt: checksum mismatch") for p in problems)
    with pytest.raises(DataError, match=r"^biwi_hotel.txt:42: "):
        eth_ucy.load_recording("biwi_hotel.txt", copy_dir)


def test_missing_file_is_reported(copy_dir):
    (copy_dir / "students003.txt").unlink()
    problems, _ = eth_ucy.check(copy_dir)
    assert problems == [f"students003.txt: missing from {copy_dir}"]
    with pytest.raises(DataError, match="file not found"):
        eth_ucy.load_scene("univ", copy_dir)


def test_wrong_checksum_is_reported(copy_dir):
    path = copy_dir / "crowds_zara01.txt"
    path.write_text(path.read_text().replace("13.4487205051", "13.4487205052", 1))
    problems, _ = eth_ucy.check(copy_dir)
    assert len(problems) == 1 and problems[0].startswith("crowds_zara01.txt: checksum mismatch")


def test_bad_frame_ids_and_field_counts():
    _, problems = eth_ucy._parse_lines("x.txt", "15\t1\t0\t0\n10\t1\t0\n10\t1\t0\t0\n\n")
    assert problems == [
        "x.txt:1: frame id 15 is not a non-negative multiple of 10",
        "x.txt:2: expected 4 fields (frame track x y), got 3",
        "x.txt:4: empty line",
    ]


def test_duplicate_track_in_frame():
    rows = np.array([[10, 1, 0, 0], [10, 1, 1, 1]], float)
    with pytest.raises(DataError, match="appears twice"):
        eth_ucy.to_recording("x.txt", rows)


def test_leave_one_out_never_sees_the_test_scene():
    for scene, files in eth_ucy.SCENES.items():
        split = eth_ucy.leave_one_out(scene)
        seen = {name for name, _, _ in split.train + split.val}
        assert not seen & set(files)
        assert {name for name, _, _ in split.test} == set(files)
        assert seen == set(eth_ucy.FILES) - set(files)
    assert eth_ucy.leave_one_out(None).test == ()
    with pytest.raises(DataError, match="unknown scene"):
        eth_ucy.leave_one_out("atlantis")


def test_frame_slice_follows_split(data_dir):
    rec = eth_ucy.load_recording("crowds_zara01.txt", data_dir)
    split = eth_ucy.SPLIT_FRAME["crowds_zara01.txt"]
    train, val = rec.frame_slice(None, split), rec.frame_slice(split, None)
    assert train.frames[-1] == split - 1 and val.frames[0] == split
    assert train.n_rows + val.n_rows == rec.n_rows


def test_data_dir_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv("SHINE_DATA", str(tmp_path / "env"))
    assert eth_ucy.resolve_data_dir(tmp_path / "arg") == tmp_path / "arg"
    assert eth_ucy.resolve_data_dir() == tmp_path / "env"
    monkeypatch.delenv("SHINE_DATA")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert eth_ucy.resolve_data_dir() == tmp_path / "cache" / "shine-jax" / "eth_ucy"
