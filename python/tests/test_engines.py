"""The Ray Data and Spark snippets of doc/python.md, run as written (paths swapped for temporary
ones) in local mode: their outputs must be pct-enc's. Skipped where Ray or PySpark is not
installed (neither is a test dependency)."""

import os
import re
import shutil
import subprocess
import sys

import pytest

from conftest import REPO, TESTDATA, run

DOC = REPO / "doc" / "python.md"


def snippet(marker):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    (block,) = [b for b in blocks if marker in b]
    return block


@pytest.mark.parametrize("engine, marker", [("ray", "ray.data"), ("pyspark", "pyspark")])
def test_the_documented_snippet_writes_what_pct_enc_writes(tmp_path, pct_enc, engine, marker):
    pytest.importorskip(engine)
    if engine == "pyspark" and not shutil.which("java"):
        pytest.skip("PySpark needs a Java runtime")
    drive = tmp_path / "drive"
    drive.mkdir()
    for name in ("ouster-os0-32.bin", "ply/hdl32e_head4000.ply", "pcd/car6.pcd"):
        shutil.copy(TESTDATA / name, drive)
    code = snippet(marker).replace("/shared/drive/*.bin", f"{drive}/*").replace("/shared/archive", f"{tmp_path / 'out'}")
    run(pct_enc, *sorted(drive.iterdir()), "-o", f"{tmp_path / 'cli'}/", "-q")
    # Spark's workers run PYSPARK_PYTHON, this interpreter (with pct) rather than PATH's python3.
    env = dict(os.environ, PYSPARK_PYTHON=sys.executable)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "0 failed" in proc.stdout
    out = {p.name: p.read_bytes() for p in (tmp_path / "out").iterdir()}
    assert out == {p.name: p.read_bytes() for p in (tmp_path / "cli").iterdir()} and len(out) == 3
