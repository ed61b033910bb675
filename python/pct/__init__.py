"""PCT, a point-cloud codec for LiDAR sweeps and HD-map tiles, from Python.

encode / decode work on numpy arrays and bytes; encode_file / decode_file on files of every
format the command-line tools read and write (KITTI .bin, PLY, PCD, LAS, LAZ); info tells what a
.pct file holds. The same options give the same bytes as ``pct-enc``. Errors raise ValueError
(bad input or options) or OSError (I/O) with the tools' messages; what a file will not keep is
raised as a PctWarning. The GIL is released while coding, so threads code in parallel.

``python -m pct.archive INPUTS... -o OUTDIR`` compresses many files on a Dask cluster
(see pct.archive). from_laspy / to_laspy convert to and from laspy.
"""

from ._pct import (
    FORMAT_VERSION,
    PctWarning,
    decode,
    decode_file,
    encode,
    encode_file,
    info,
)
from ._laspy import from_laspy, to_laspy

__all__ = [
    "FORMAT_VERSION",
    "PctWarning",
    "decode",
    "decode_file",
    "encode",
    "encode_file",
    "info",
    "from_laspy",
    "to_laspy",
]
