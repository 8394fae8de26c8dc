"""Download the ETH/UCY files from a public mirror, verified by SHA256, written atomically.

Every missing or wrong file is downloaded into a temporary directory beside the destination and
checked against its known checksum; only when all of them verify are they renamed into place.
On any failure nothing new is left behind. Files already present with the right checksum are kept
and not downloaded again, so a complete directory needs no network (nor write access).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path

from shine_train.eth_ucy import CHECKSUMS, FILES, DataError, sha256

#: The full (unsplit) files as published with Trajectron++ (same bytes as the Social-GAN release).
DEFAULT_URL_BASE = ("https://raw.githubusercontent.com/StanfordASL/Trajectron-plus-plus/"
                    "master/experiments/pedestrians/raw/raw/all_data")


def _download(url: str, dest: Path, timeout: float, progress: Callable[[int], None]) -> str:
    """Stream url to dest; return the hex SHA256 of what was written."""
    h = hashlib.sha256()
    with urllib.request.urlopen(url, timeout=timeout) as response, open(dest, "wb") as out:
        for chunk in iter(lambda: response.read(1 << 16), b""):
            out.write(chunk)
            h.update(chunk)
            progress(len(chunk))
    return h.hexdigest()


def fetch(dest: str | os.PathLike, url_base: str = DEFAULT_URL_BASE, timeout: float = 60.0,
          show_progress: bool = True) -> dict[str, str]:
    """Make dest hold all eight verified files. Returns {file: 'kept' | 'downloaded'}.

    Raises DataError (one line) on any failure, leaving dest as it was.
    """
    dest = Path(dest)
    status = {name: "kept" for name in FILES
              if (dest / name).is_file() and sha256(dest / name) == CHECKSUMS[name]}
    needed = [name for name in FILES if name not in status]
    if not needed:
        return status
    created = [p for p in (dest, *dest.parents) if not p.exists()]
    try:
        dest.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".fetch-", dir=dest))
    except OSError as e:
        raise DataError(f"{dest}: cannot write there ({e.strerror or e})") from None
    bar = None
    done = False
    try:
        if show_progress:
            from tqdm import tqdm
            bar = tqdm(total=len(needed), unit="file", desc="shine data fetch", leave=False)
        for name in needed:
            url = f"{url_base.rstrip('/')}/{name}"
            try:
                digest = _download(url, staging / name, timeout, lambda n: None)
            except (urllib.error.URLError, OSError, ValueError) as e:
                reason = getattr(e, "reason", None) or getattr(e, "strerror", None) or e
                raise DataError(f"{name}: download from {url} failed ({reason})") from None
            if digest != CHECKSUMS[name]:
                raise DataError(f"{name}: checksum mismatch after download from {url} "
                                f"(sha256 {digest[:12]}..., expected {CHECKSUMS[name][:12]}...)")
            if bar is not None:
                bar.update(1)
        for name in needed:
            os.replace(staging / name, dest / name)
            status[name] = "downloaded"
        done = True
    finally:
        if bar is not None:
            bar.close()
        shutil.rmtree(staging, ignore_errors=True)
        if not done:
            for directory in created:  # deepest first: remove only what we made, if empty
                try:
                    directory.rmdir()
                except OSError:
                    break
    return status
