"""Compress many point-cloud files on a Dask cluster:

    python -m pct.archive INPUTS... -o OUTDIR [--scheduler ADDRESS] [--workers N] [pct-enc options]

OUTDIR and its files are byte-identical to what ``pct-enc INPUTS -o OUTDIR/`` writes: each input
becomes OUTDIR/STEM.pct through :func:`pct.encode_file`, written atomically (a complete file or
none). One task codes one file, or a group of small files (``--group-mb``), each with one thread
(``--threads``): the cluster's workers are the parallelism. Without ``--scheduler`` a local
cluster of ``--workers`` processes runs the tasks; with it, the cluster at that address does
(every worker must see INPUTS and OUTDIR at the same paths: a shared filesystem). A failed input
is reported and the rest go ahead; the exit status is 1 when any failed. A progress bar and a
summary (files, points, bytes in and out, points/s) go to stderr.

The per-file function, :func:`encode_group`, is what Ray Data or Spark would map over the file
list too (doc/python.md).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import pct
from pct import _pct

#: Each input's output in OUTDIR, as ``pct-enc INPUTS -o OUTDIR/`` names them (creates OUTDIR;
#: two inputs with one stem are a ValueError naming both).
output_paths = _pct.output_paths

#: Files smaller than this are grouped into tasks of about this many bytes (a KITTI sweep is
#: ~1.9 MB, so a task codes a few sweeps and the scheduler's per-task cost stays small).
DEFAULT_GROUP_BYTES = 8 << 20


def _message(e: BaseException) -> str:
    """The library's message: an OSError carries it as strerror (its str() adds "[Errno N]")."""
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    if isinstance(e, (OSError, ValueError)):
        return str(e)
    return f"{type(e).__name__}: {e}"


def encode_group(jobs: Sequence[Tuple[str, str]], options: Dict[str, Any]) -> List[Dict[str, Any]]:
    """Encodes each (input, output) pair with :func:`pct.encode_file` and ``options``; a failure
    is recorded and the next file goes ahead. Returns one result dict per pair: input, output,
    ok, and points, bytes_in, bytes, notes (the PctWarnings) or error."""
    results = []
    for src, dst in jobs:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", pct.PctWarning)
                r = pct.encode_file(src, dst, **options)
            results.append(
                {
                    "input": src,
                    "output": dst,
                    "ok": True,
                    "points": r["points"],
                    "bytes_in": r["bytes_in"],
                    "bytes": r["bytes"],
                    "notes": [str(w.message) for w in caught],
                }
            )
        except Exception as e:  # noqa: BLE001 - reported, and the other files go ahead
            results.append({"input": src, "output": dst, "ok": False, "error": _message(e)})
    return results


def groups(pairs: Sequence[Tuple[str, str]], group_bytes: int) -> List[List[Tuple[str, str]]]:
    """Consecutive pairs whose inputs add up to at most ``group_bytes`` share a task; a larger
    file has its own (0: one task per file)."""
    out: List[List[Tuple[str, str]]] = []
    size = 0
    for pair in pairs:
        try:
            n = os.path.getsize(pair[0])
        except OSError:
            n = 0  # encode_file reports why it cannot be read
        if not out or group_bytes <= 0 or size + n > group_bytes:
            out.append([])
            size = 0
        out[-1].append(pair)
        size += n
    return out


@dataclass
class Summary:
    """What a run did."""

    files: int = 0
    failed: int = 0
    points: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    seconds: float = 0.0
    workers: int = 0
    errors: List[str] = field(default_factory=list)

    @property
    def points_per_second(self) -> float:
        return self.points / self.seconds if self.seconds > 0 else 0.0

    def line(self) -> str:
        ratio = 100.0 * self.bytes_out / self.bytes_in if self.bytes_in else 0.0
        bpp = 8.0 * self.bytes_out / self.points if self.points else 0.0
        return (
            f"{self.files} files ({self.failed} failed): {self.points} points, {self.bytes_in} bytes in, "
            f"{self.bytes_out} bytes out ({ratio:.1f} %, {bpp:.3f} bits/point), {self.seconds:.2f} s, "
            f"{self.points_per_second:,.0f} points/s, {self.bytes_in / 1e6 / max(self.seconds, 1e-9):.1f} MB/s in, "
            f"{self.workers} workers"
        )


class Progress:
    """A progress bar on stderr: redrawn in place on a terminal, a line per tenth elsewhere."""

    def __init__(self, total: int, enabled: bool = True, stream: Any = None):
        self.total, self.done, self.enabled = total, 0, enabled
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.perf_counter()
        self.shown_tenth = -1

    def say(self, line: str) -> None:
        """Prints a line above the bar."""
        if self.tty and self.enabled:
            self.stream.write("\r\x1b[K")
        self.stream.write(line + "\n")
        self.draw()

    def advance(self, n: int) -> None:
        self.done += n
        self.draw()

    def draw(self) -> None:
        if not self.enabled or self.total == 0:
            return
        tenth = self.done * 10 // self.total
        if not self.tty and tenth == self.shown_tenth:
            return
        self.shown_tenth = tenth
        width = 30
        full = self.done * width // self.total
        bar = "#" * full + "." * (width - full)
        text = f"[{bar}] {self.done}/{self.total} files, {time.perf_counter() - self.start:.1f} s"
        self.stream.write(("\r" + text) if self.tty else (text + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")


def archive(
    inputs: Sequence[str],
    outdir: str,
    *,
    client: Any = None,
    scheduler: Optional[str] = None,
    workers: Optional[int] = None,
    group_bytes: int = DEFAULT_GROUP_BYTES,
    progress: bool = True,
    quiet: bool = False,
    **options: Any,
) -> Summary:
    """Encodes each input to OUTDIR/STEM.pct on a Dask cluster: ``client`` if given, else the
    scheduler at ``scheduler``, else a local cluster of ``workers`` processes (default: one per
    core). ``options`` are :func:`pct.encode_file`'s (``threads`` defaults to 1 per file).
    Output names are checked before anything is written (two inputs with one stem are an error,
    as for pct-enc). Returns the Summary; failures are in ``errors``."""
    from dask.distributed import Client, LocalCluster, as_completed

    inputs = [os.fspath(i) for i in inputs]
    options.setdefault("threads", 1)
    _pct.check_encode_file_options(**options)
    outputs = [os.fspath(p) for p in output_paths(inputs, os.fspath(outdir))]
    tasks = groups(list(zip(inputs, outputs)), group_bytes)
    cluster = None
    own_client = client is None
    if own_client:
        if scheduler:
            client = Client(scheduler)
            if workers:
                client.wait_for_workers(workers)
        else:
            cluster = LocalCluster(
                n_workers=workers or os.cpu_count() or 1,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            client = Client(cluster)
    summary = Summary(workers=len(client.scheduler_info().get("workers", {})))
    bar = Progress(len(inputs), enabled=progress)
    try:
        start = time.perf_counter()
        futures = [client.submit(encode_group, t, options, pure=False) for t in tasks]
        bar.draw()
        for future in as_completed(futures):
            results = future.result()
            for r in results:
                summary.files += 1
                if r["ok"]:
                    summary.points += r["points"]
                    summary.bytes_in += r["bytes_in"]
                    summary.bytes_out += r["bytes"]
                    if not quiet:
                        for note in r["notes"]:
                            bar.say(f"pct.archive: note: {note}")
                else:
                    summary.failed += 1
                    summary.errors.append(r["error"])
                    bar.say(f"pct.archive: error: {r['error']}")
            bar.advance(len(results))
        summary.seconds = time.perf_counter() - start
    finally:
        bar.close()
        if own_client:
            client.close()
            if cluster is not None:
                cluster.close()
    return summary


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m pct.archive",
        description="Compress point clouds to OUTDIR/NAME.pct on a Dask cluster, byte-identical to "
        "pct-enc INPUTS -o OUTDIR/.",
    )
    p.add_argument("inputs", nargs="+", help="input point clouds (KITTI .bin, PLY, PCD, LAS, LAZ)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory (created if missing)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler (tcp://host:8786); default: a local cluster")
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="local cluster: N worker processes (default: one per core); with --scheduler: wait for N workers",
    )
    p.add_argument(
        "--group-mb",
        type=float,
        default=DEFAULT_GROUP_BYTES / (1 << 20),
        metavar="MB",
        help="files smaller than this share tasks of about this size (0: one task per file; default %(default)s)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no notes; errors and summary only")
    enc = p.add_argument_group("pct-enc options (see pct-enc --help)")
    enc.add_argument("--format")
    enc.add_argument("--precision", type=float, default=None)
    enc.add_argument("--direct", action="store_true")
    enc.add_argument("--voxel-size")
    enc.add_argument("--merge-duplicates", action="store_true")
    enc.add_argument("--no-refine", action="store_true")
    enc.add_argument("--max-version", metavar="1.N")
    for what in ("intensity", "classification", "returns", "flags", "colour", "scan"):
        enc.add_argument(f"--no-{what}", action="store_true")
    enc.add_argument("--keep-order", action="store_true")
    enc.add_argument("--strict", action="store_true")
    enc.add_argument("-f", "--force", action="store_true")
    enc.add_argument("--threads", type=int, default=1, help="threads per file (default 1: the workers are the parallelism)")
    enc.add_argument("--code-len", type=int)
    enc.add_argument("--model")
    return p


def _options(args: argparse.Namespace) -> Dict[str, Any]:
    """The encode_file options the flags ask for (only those given, so the defaults are
    pct-enc's own)."""
    out: Dict[str, Any] = {"precision": args.precision, "threads": args.threads}
    for name in ("format", "voxel_size", "max_version", "code_len", "model"):
        if getattr(args, name) is not None:
            out[name] = getattr(args, name)
    flags: Iterable[str] = (
        "direct",
        "merge_duplicates",
        "no_refine",
        "no_intensity",
        "no_classification",
        "no_returns",
        "no_flags",
        "no_colour",
        "no_scan",
        "keep_order",
        "strict",
        "force",
    )
    out.update({name: True for name in flags if getattr(args, name)})
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    try:
        summary = archive(
            args.inputs,
            args.output,
            scheduler=args.scheduler,
            workers=args.workers,
            group_bytes=int(args.group_mb * (1 << 20)),
            progress=not args.quiet,
            quiet=args.quiet,
            **_options(args),
        )
    except (OSError, ValueError) as e:
        print(f"pct.archive: error: {_message(e)}", file=sys.stderr)
        return 1
    print(f"pct.archive: {summary.line()}", file=sys.stderr)
    if summary.failed:
        print(
            f"pct.archive: {summary.failed} of {summary.files} inputs failed; their outputs were not written",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
