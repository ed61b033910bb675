"""Shared fixtures: the repository's testdata/ and the pct-enc / pct-dec binaries the bindings are
compared with (found as $PCT_BIN_DIR/NAME, $CARGO_TARGET_DIR/release/NAME, or on PATH)."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TESTDATA = REPO / "testdata"

#: Every fixture of testdata/ that pct-enc reads, one per format and layout.
INPUTS = [
    TESTDATA / "ouster-os0-32.bin",
    TESTDATA / "ply" / "bun000_head2000.ply",
    TESTDATA / "ply" / "hdl32e_head4000.ply",
    TESTDATA / "pcd" / "bun0.pcd",
    TESTDATA / "pcd" / "car6.pcd",
    TESTDATA / "las" / "1.2-with-color.las",
    TESTDATA / "las" / "fullwave.laz",
]


def _binary(name: str) -> str:
    candidates = []
    if os.environ.get("PCT_BIN_DIR"):
        candidates.append(Path(os.environ["PCT_BIN_DIR"]) / name)
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    candidates.append(target / "release" / name)
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which(name)
    if found:
        return found
    raise RuntimeError(
        f"{name} not found (looked in {', '.join(map(str, candidates))} and PATH): build it with "
        "`cargo build --release -p pct` and set PCT_BIN_DIR or CARGO_TARGET_DIR"
    )


@pytest.fixture(scope="session")
def pct_enc() -> str:
    return _binary("pct-enc")


@pytest.fixture(scope="session")
def pct_dec() -> str:
    return _binary("pct-dec")


def run(*cmd, check=True) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=check)
