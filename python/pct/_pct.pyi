"""Type stubs of pct._pct, the Rust extension that the pct package re-exports."""

import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt
from typing_extensions import NotRequired, Unpack

FORMAT_VERSION: str
"""The newest .pct format version this build writes, "1.N"."""

StrPath = Union[str, "os.PathLike[str]"]
Buffer = Union[bytes, bytearray, memoryview, npt.NDArray[np.uint8]]
Region = Union[str, Sequence[float]]

class PctWarning(UserWarning):
    """What a file will not keep (attributes a format or version has no room for, non-finite
    points dropped): the notes pct-enc and pct-dec print on stderr."""

class Options(TypedDict, total=False):
    """pct-enc's flags, dashes as underscores; each means what the flag does."""

    merge_duplicates: bool
    """One point per occupied cell (far fewer bits at coarse precisions; with refinement, a
    density table gives the decoded cloud about the input's count back)."""
    code_len: Optional[int]
    """Offer voxels to the learned transform with the embedded model of this code length (9, 18,
    36 or 72)."""
    model: Optional[StrPath]
    """Offer voxels to the learned transform with this model file (.pctm)."""
    direct: bool
    """Code every voxel in direct mode."""
    voxel_size: Union[None, float, Sequence[float], str]
    """Voxel size in metres: one value, (x, y, z) or "x,y,z"."""
    no_refine: bool
    """Every direct point at its cell's centre: no refinement filter, no density table."""
    max_version: Optional[str]
    """The newest format version to write, "1.1" to FORMAT_VERSION."""
    no_intensity: bool
    no_classification: bool
    no_returns: bool
    no_flags: bool
    no_colour: bool
    no_scan: bool
    """Never code in scan order, only in the voxel grid."""
    keep_order: bool
    """Decode in the input's order: scan order with the points as they came for a sweep scan
    order can code, the records layout (spec 8.12) for any other input."""
    strict: bool
    """Raise ValueError on non-finite coordinates instead of dropping those points."""
    threads: int
    """Worker threads, 0 = all cores; the bytes do not depend on it."""

class EncodeOptions(Options, total=False):
    source_format: Optional[str]
    """The format name the header records (kitti, ply, pcd, las, laz); pct-enc records the
    input's."""

class EncodeFileOptions(Options, total=False):
    format: Optional[str]
    """The input's format (kitti, ply, pcd, las, laz); default: its magic bytes, then its
    extension."""
    force: bool
    """Overwrite the output if it exists."""

class Vlr(TypedDict):
    user_id: str
    record_id: int
    description: str
    data: bytes

class LasHeader(TypedDict, total=False):
    """The LAS header fields and (E)VLRs a .pct keeps (spec §5 LASM)."""

    version: Tuple[int, int]
    point_format: int
    scale: Tuple[float, float, float]
    offset: Tuple[float, float, float]
    file_source_id: int
    global_encoding: int
    guid: bytes
    system_identifier: str
    generating_software: str
    creation: Optional[Tuple[int, int]]
    """(day of year, year), or None when the source left it unset."""
    vlrs: List[Vlr]
    evlrs: List[Vlr]

class Cloud(TypedDict):
    """A decoded cloud: xyz and the attributes the file has."""

    xyz: npt.NDArray[np.float64]
    """(N, 3) positions in metres."""
    intensity: NotRequired[npt.NDArray[np.float32]]
    classification: NotRequired[npt.NDArray[np.uint8]]
    returns: NotRequired[npt.NDArray[np.uint8]]
    """(N, 2): return number, number of returns."""
    flags: NotRequired[npt.NDArray[np.uint8]]
    """Bit 0 synthetic, 1 key point, 2 withheld, 3 overlap."""
    colour: NotRequired[npt.NDArray[np.uint16]]
    """(N, 3) red, green, blue on LAS's 16-bit scale."""
    las: NotRequired[LasHeader]

def encode(
    xyz: npt.ArrayLike,
    intensity: Optional[npt.ArrayLike] = None,
    precision: float = 0.01,
    *,
    classification: Optional[npt.ArrayLike] = None,
    returns: Optional[npt.ArrayLike] = None,
    flags: Optional[npt.ArrayLike] = None,
    colour: Optional[npt.ArrayLike] = None,
    las: Optional[LasHeader] = None,
    **options: Unpack[EncodeOptions],
) -> bytes:
    """Encodes a point cloud given as numpy arrays, as pct-enc encodes a file holding it.

    xyz is an (N, 3) float64 or float32 array (borrowed until the one copy into the codec's
    cloud, made without the GIL). intensity is N numbers (kept as float32); classification and
    flags are N uint8, returns (N, 2) uint8, colour (N, 3) uint16; las a LAS header dict as
    decode() and from_laspy() give it. Every coordinate of a direct voxel decodes within
    precision / 2 (plus refinement, spec §10.1) of the input.

    Raises ValueError for bad arrays or options. Returns the .pct file's bytes.
    """

def decode(
    data: Buffer,
    region: Optional[Region] = None,
    *,
    no_refine: bool = False,
    model: Optional[StrPath] = None,
    threads: int = 0,
) -> Cloud:
    """Decodes the bytes of a .pct file (bytes and read-only buffers borrowed, not copied).

    region is (xmin, ymin, xmax, ymax), (xmin, ymin, zmin, xmax, ymax, zmax) or pct-dec's
    --region string: only the chunks that may hold such points are decoded, and the points are
    those a whole decoding has there. The arrays own the decoder's memory (no copy).

    Raises ValueError for a corrupt or unsupported file.
    """

class EncodedFile(TypedDict):
    input: Path
    output: Path
    format: str
    points: int
    coded_points: int
    bytes_in: int
    bytes: int

class DecodedFile(TypedDict):
    input: Path
    output: Path
    format: str
    points: int

def encode_file(
    src: StrPath, dst: StrPath, precision: float | None = None, **options: Unpack[EncodeFileOptions]
) -> EncodedFile:
    """Compresses src (KITTI .bin, PLY, PCD, LAS, LAZ) to the .pct file dst as
    ``pct-enc SRC -o DST`` does: the same bytes, written atomically. precision None is pct-enc
    without --precision: 1 cm, and a LAS/LAZ tile at its own scale, exactly. dst may be a directory
    (existing, or ending in /) for dst/NAME.pct.

    Raises OSError (FileNotFoundError, FileExistsError, ...) for I/O, ValueError for bad input.
    """

def decode_file(
    src: StrPath,
    dst: StrPath,
    *,
    format: Optional[str] = None,
    ascii: bool = False,
    force: bool = False,
    force_float32: bool = False,
    region: Optional[Region] = None,
    no_refine: bool = False,
    model: Optional[StrPath] = None,
    threads: int = 0,
) -> DecodedFile:
    """Decompresses the .pct file src to dst (.ply, .bin, .pcd, .las, .laz) as
    ``pct-dec SRC -o DST`` does, written atomically, with the intensities rescaled for the output
    format as pct-dec rescales them. force_float32 writes KITTI or PCD (float32 coordinates)
    without the warning that this moves the points.

    Raises OSError for I/O, ValueError for a corrupt file or an unknown format.
    """

def info(path_or_bytes: Union[StrPath, Buffer]) -> Dict[str, Any]:
    """What a .pct file holds, from its header and sections: version, size, points,
    bits_per_point, voxels, chunks, partition, source_format, precision, voxel_size, voxel_cells,
    origin, bbox_min, bbox_max, intensity, classification, returns, flags, colour, colour_bits,
    model_hash, refine_filter, density, las and sections."""

def output_paths(inputs: Sequence[StrPath], outdir: StrPath) -> List[Path]:
    """Each input's output in outdir as ``pct-enc INPUTS -o OUTDIR/`` names them; creates outdir."""

def check_encode_file_options(precision: float | None = None, **options: Unpack[EncodeFileOptions]) -> None:
    """Raises what encode_file would for these options, before any file is read."""
