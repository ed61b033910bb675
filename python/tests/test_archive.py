"""python -m pct.archive on a 2-worker local Dask cluster: OUTDIR byte-identical to pct-enc's,
failures reported while the rest go ahead, bad options refused before anything is written."""

import subprocess
import sys

import pytest

from conftest import INPUTS, run

distributed = pytest.importorskip("distributed")

import pct.archive  # noqa: E402


def listing(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module")
def client(cluster):
    from dask.distributed import Client

    with Client(cluster) as c:
        yield c


def test_two_worker_archive_is_byte_identical_to_pct_enc(tmp_path, pct_enc):
    run(pct_enc, *INPUTS, "-o", f"{tmp_path / 'cli'}/", "-q")
    # --group-mb 0.1: the small fixtures go in several groups, the Ouster sweep alone.
    proc = subprocess.run(
        [sys.executable, "-m", "pct.archive", *map(str, INPUTS), "-o", str(tmp_path / "dask"), "--workers", "2", "--group-mb", "0.1"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert listing(tmp_path / "dask") == listing(tmp_path / "cli")
    assert len(listing(tmp_path / "cli")) == len(INPUTS)
    summary = [l for l in proc.stderr.splitlines() if "files (0 failed)" in l]
    assert summary and "points/s" in summary[0] and "2 workers" in summary[0], proc.stderr
    assert f"{len(INPUTS)}/{len(INPUTS)} files" in proc.stderr, "the progress bar reached the end"


def test_a_cluster_by_its_scheduler_address_with_pct_enc_options(tmp_path, pct_enc, cluster):
    flags = ["--precision", "0.1", "--merge-duplicates", "--max-version", "1.5"]
    run(pct_enc, *INPUTS, "-o", f"{tmp_path / 'cli'}/", "-q", *flags)
    proc = subprocess.run(
        [sys.executable, "-m", "pct.archive", *map(str, INPUTS), "-o", str(tmp_path / "dask"), "-q", *flags,
         "--scheduler", cluster.scheduler_address, "--workers", "2"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert listing(tmp_path / "dask") == listing(tmp_path / "cli") and len(listing(tmp_path / "cli")) == len(INPUTS)


def test_failed_inputs_are_reported_and_the_rest_go_ahead(tmp_path, pct_enc, client):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n")
    missing = tmp_path / "missing.bin"
    inputs = [INPUTS[1], bad, INPUTS[3], missing, INPUTS[0]]
    cli = run(pct_enc, *inputs, "-o", f"{tmp_path / 'cli'}/", "-q", check=False)
    assert cli.returncode == 1
    summary = pct.archive.archive(inputs, tmp_path / "dask", client=client, progress=False, group_bytes=0)
    assert (summary.files, summary.failed) == (5, 2)
    cli_errors = sorted(l.split(": error: ", 1)[1] for l in cli.stderr.splitlines() if ": error: " in l)
    assert sorted(summary.errors) == cli_errors
    assert listing(tmp_path / "dask") == listing(tmp_path / "cli")
    assert sorted(listing(tmp_path / "dask")) == ["bun0.pct", "bun000_head2000.pct", "ouster-os0-32.pct"]
    assert summary.points > 0 and summary.bytes_out == sum(map(len, listing(tmp_path / "dask").values()))


def test_bad_options_fail_once_before_anything_is_written(tmp_path, client):
    with pytest.raises(ValueError, match="--max-version 9: expected 1.1 to 1.18"):
        pct.archive.archive(INPUTS, tmp_path / "out", client=client, max_version="9")
    assert not (tmp_path / "out").exists()


def test_two_inputs_with_one_name_are_refused_before_anything_is_written(tmp_path, client):
    (tmp_path / "a").mkdir()
    twin = tmp_path / "a" / INPUTS[0].name
    twin.write_bytes(INPUTS[0].read_bytes())
    with pytest.raises(ValueError, match="would both be written to"):
        pct.archive.archive([INPUTS[0], twin], tmp_path / "out", client=client)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_groups_put_small_files_together_and_large_ones_alone(tmp_path):
    small = [(str(p), "x") for p in INPUTS[1:5]]
    assert len(pct.archive.groups(small, 1 << 30)) == 1
    assert len(pct.archive.groups(small, 0)) == len(small)
    big = [(str(INPUTS[0]), "x")] + small
    assert [len(g) for g in pct.archive.groups(big, 100_000)][0] == 1
