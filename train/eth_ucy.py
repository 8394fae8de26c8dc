"""ETH/UCY pedestrian data: the eight raw files, their checksums, scenes and leave-one-out splits.

Raw format (docs/reference.md, 'ETH/UCY data'): tab-separated `frame_id track_id x y`, metres in
the world frame, frame ids every 10 (2.5 Hz, dt = 0.4 s). A file loads into a `Recording`: dense
arrays over frame index (frame_id / 10, relative to the first frame) and track, with a presence
mask.

The data directory is `--data-dir` if given, else `$SHINE_DATA`, else a per-user cache directory
(`$XDG_CACHE_HOME/shine-jax/eth_ucy`, default `~/.cache/shine-jax/eth_ucy`). The data carries no
licence of its own: it is read from there and never shipped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

import numpy as np

from shine_jax.errors import DataError, ShineError  # noqa: F401 (DataError re-exported)

DT = 0.4  #: seconds between frames
FRAME_STEP = 10  #: frame-id increment between consecutive samples

#: SHA256 of each expected file.
CHECKSUMS: dict[str, str] = {
    "biwi_eth.txt": "cf8d3fd342a15f409ebc2a1fc76b91a0f06390bd21f1e11410f3859331ab082b",
    "biwi_hotel.txt": "9caa771bb9153d6b809dd0916b6f86761b641e6bbb15e766c1de3133fbbb7fcf",
    "crowds_zara01.txt": "1147a1962a09abfb86f28c6cddcac862e095a0cf129b3016385b69eacdd09d85",
    "crowds_zara02.txt": "8a649d0f8c9ae75c87c4d23a85f892786b0aa30266e996c7be03e69dafff22ff",
    "crowds_zara03.txt": "16b3e899932c4baacd07f45013d5b921f90bc5a29eb2b0fe42f4d7c904ac3108",
    "students001.txt": "a6d87f278d94136fe39b8be91555487a29ac77259ae403b9dba2d5c18caf7b5b",
    "students003.txt": "e25798b660634330aa89f8bb259425de720e84d0873902726c1d1f4ccff21d6c",
    "uni_examples.txt": "61f432c0ab3070ed0ef150fbeabcd7baf839cab5495a46e6105bd747f0a092a7",
}
FILES: tuple[str, ...] = tuple(CHECKSUMS)

#: The five evaluation scenes of Table I and their files.
SCENES: dict[str, tuple[str, ...]] = {
    "eth": ("biwi_eth.txt",),
    "hotel": ("biwi_hotel.txt",),
    "univ": ("students001.txt", "students003.txt"),
    "zara1": ("crowds_zara01.txt",),
    "zara2": ("crowds_zara02.txt",),
}
#: Files used only as extra training data.
EXTRA_TRAINING: tuple[str, ...] = ("crowds_zara03.txt", "uni_examples.txt")

#: Train/val split point of each file, in frame index units (frame_id / 10): frames before it
#: train, frames from it on validate (the common split of the trajectory-prediction literature).
SPLIT_FRAME: dict[str, int] = {
    "biwi_eth.txt": 946,
    "biwi_hotel.txt": 1440,
    "crowds_zara01.txt": 711,
    "crowds_zara02.txt": 841,
    "crowds_zara03.txt": 603,
    "students001.txt": 355,
    "students003.txt": 432,
    "uni_examples.txt": 594,
}


def cache_dir() -> Path:
    """Per-user default data directory."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "shine-jax" / "eth_ucy"


def resolve_data_dir(data_dir: str | os.PathLike | None = None) -> Path:
    """The data directory: the argument, else $SHINE_DATA, else cache_dir()."""
    if data_dir:
        return Path(data_dir)
    env = os.environ.get("SHINE_DATA")
    return Path(env) if env else cache_dir()


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _parse_lines(name: str, text: str) -> tuple[np.ndarray, list[str]]:
    """Rows (n, 4) float64 of the lines that parse, and one message per line that does not."""
    rows, problems = [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            problems.append(f"{name}:{lineno}: empty line")
            continue
        fields = line.split()
        if len(fields) != 4:
            problems.append(f"{name}:{lineno}: expected 4 fields (frame track x y), got "
                            f"{len(fields)}")
            continue
        try:
            values = [float(v) for v in fields]
        except ValueError:
            problems.append(f"{name}:{lineno}: not a number in {line.strip()!r}")
            continue
        if not all(np.isfinite(values)):
            problems.append(f"{name}:{lineno}: non-finite value in {line.strip()!r}")
            continue
        frame = values[0]
        if frame < 0 or frame != round(frame) or round(frame) % FRAME_STEP:
            problems.append(f"{name}:{lineno}: frame id {fields[0]} is not a non-negative "
                            f"multiple of {FRAME_STEP}")
            continue
        rows.append(values)
    return np.asarray(rows, np.float64).reshape(-1, 4), problems


def parse_file(path: str | os.PathLike) -> np.ndarray:
    """Rows (n, 4) [frame_id, track_id, x, y] of a raw file; DataError on the first bad line."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise DataError(f"{path}: not UTF-8 text (byte {e.start})") from None
    rows, problems = _parse_lines(path.name, text)
    if problems:
        raise DataError(problems[0])
    return rows


def check(data_dir: str | os.PathLike | None = None) -> tuple[list[str], dict[str, int]]:
    """Check every expected file: present, known SHA256, every line parses.

    Returns (problems, rows per file): one message per problem, naming file and line.
    """
    root = resolve_data_dir(data_dir)
    problems: list[str] = []
    counts: dict[str, int] = {}
    if not root.is_dir():
        return [f"{root}: data directory not found (set --data-dir or SHINE_DATA, "
                "or run `shine data fetch`)"], counts
    for name in FILES:
        path = root / name
        if not path.is_file():
            problems.append(f"{name}: missing from {root}")
            continue
        digest = sha256(path)
        if digest != CHECKSUMS[name]:
            problems.append(f"{name}: checksum mismatch (sha256 {digest[:12]}..., expected "
                            f"{CHECKSUMS[name][:12]}...)")
        rows, bad = _parse_lines(name, path.read_text(errors="replace"))
        problems.extend(bad)
        counts[name] = len(rows)
    return problems, counts


@dataclasses.dataclass(frozen=True)
class Recording:
    """One raw file as dense arrays.

    frames (T,) int frame index (frame_id / 10), consecutive from the first frame;
    track_ids (P,) int; positions (T, P, 2) float32 metres (0 where absent);
    present (T, P) bool; n_rows the number of rows of the file.
    """

    name: str
    frames: np.ndarray
    track_ids: np.ndarray
    positions: np.ndarray
    present: np.ndarray
    n_rows: int

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    @property
    def n_tracks(self) -> int:
        return len(self.track_ids)

    def frame_slice(self, start: int | None = None, stop: int | None = None) -> Recording:
        """The part with frame index in [start, stop) (absolute frame indices)."""
        lo = 0 if start is None else int(np.searchsorted(self.frames, start))
        hi = self.n_frames if stop is None else int(np.searchsorted(self.frames, stop))
        present = self.present[lo:hi]
        keep = present.any(axis=0)
        return Recording(self.name, self.frames[lo:hi], self.track_ids[keep],
                         self.positions[lo:hi][:, keep], present[:, keep],
                         int(present.sum()))


def to_recording(name: str, rows: np.ndarray) -> Recording:
    """Dense arrays from rows (n, 4) of one file."""
    frame_idx = np.rint(rows[:, 0] / FRAME_STEP).astype(np.int64)
    first = int(frame_idx.min()) if len(rows) else 0
    n_frames = int(frame_idx.max()) - first + 1 if len(rows) else 0
    track_ids, track_col = np.unique(np.rint(rows[:, 1]).astype(np.int64), return_inverse=True)
    positions = np.zeros((n_frames, len(track_ids), 2), np.float32)
    present = np.zeros((n_frames, len(track_ids)), bool)
    t = frame_idx - first
    duplicate = np.zeros(len(rows), bool)
    order = np.lexsort((track_col, t))
    key = t[order] * len(track_ids) + track_col[order]
    duplicate[order[1:]] = key[1:] == key[:-1]
    if duplicate.any():
        i = int(np.flatnonzero(duplicate)[0])
        raise DataError(f"{name}:{i + 1}: track {int(rows[i, 1])} appears twice in frame "
                        f"{int(rows[i, 0])}")
    positions[t, track_col] = rows[:, 2:4]
    present[t, track_col] = True
    frames = np.arange(first, first + n_frames, dtype=np.int64)
    return Recording(name, frames, track_ids, positions, present, len(rows))


def load_recording(name: str, data_dir: str | os.PathLike | None = None) -> Recording:
    """Load one of FILES from the data directory; DataError (one line) on a bad line, then on a
    file that differs from the published data (its SHA256), so that a damaged or edited copy is
    never trained or evaluated on silently."""
    if name not in CHECKSUMS:
        raise DataError(f"{name}: unknown file (expected one of {', '.join(FILES)})")
    path = resolve_data_dir(data_dir) / name
    rows = parse_file(path)
    digest = sha256(path)
    if digest != CHECKSUMS[name]:
        raise DataError(f"{path}: checksum mismatch (sha256 {digest[:12]}..., expected "
                        f"{CHECKSUMS[name][:12]}...): not the published file; `shine data check`")
    return to_recording(name, rows)


def load_scene(scene: str, data_dir: str | os.PathLike | None = None) -> list[Recording]:
    """Recordings of one evaluation scene (eth, hotel, univ, zara1, zara2)."""
    if scene not in SCENES:
        raise DataError(f"unknown scene {scene!r} (expected one of {', '.join(SCENES)})")
    return [load_recording(name, data_dir) for name in SCENES[scene]]


@dataclasses.dataclass(frozen=True)
class Split:
    """Leave-one-out split: (file, first frame, stop frame) ranges; None means open-ended."""

    test_scene: str | None
    train: tuple[tuple[str, int | None, int | None], ...]
    val: tuple[tuple[str, int | None, int | None], ...]
    test: tuple[tuple[str, int | None, int | None], ...]


def leave_one_out(test_scene: str | None) -> Split:
    """Train and validate on every file outside test_scene, test on the whole of test_scene.

    The test scene's files never appear in train or val (a clean leave-one-out). test_scene=None
    gives the all-scene deployment split (every file in train/val, nothing in test).
    """
    if test_scene is not None and test_scene not in SCENES:
        raise DataError(f"unknown scene {test_scene!r} (expected one of {', '.join(SCENES)})")
    held_out = SCENES[test_scene] if test_scene else ()
    others = [name for name in FILES if name not in held_out]
    train = tuple((name, None, SPLIT_FRAME[name]) for name in others)
    val = tuple((name, SPLIT_FRAME[name], None) for name in others)
    test = tuple((name, None, None) for name in held_out)
    return Split(test_scene, train, val, test)


def scene_summary(data_dir: str | os.PathLike | None = None) -> dict[str, dict[str, int]]:
    """Rows, frames, tracks and duration (s) per scene, for reports."""
    out = {}
    for scene, names in {**SCENES, "extra": EXTRA_TRAINING}.items():
        recs = [load_recording(n, data_dir) for n in names]
        out[scene] = {
            "rows": sum(r.n_rows for r in recs),
            "frames": sum(r.n_frames for r in recs),
            "tracks": sum(r.n_tracks for r in recs),
            "seconds": round(sum(r.n_frames for r in recs) * DT, 1),
        }
    return out
