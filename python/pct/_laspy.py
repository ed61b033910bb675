"""laspy interop: a ``laspy.LasData`` to encode()'s arguments, and decode()'s dict to a
``laspy.LasData``, with the attributes and header fields a .pct keeps."""

from __future__ import annotations

import datetime
import uuid
from typing import Any, Dict

import numpy as np


def from_laspy(las: Any) -> Dict[str, Any]:
    """The arguments of :func:`pct.encode` for a ``laspy.LasData``:
    ``pct.encode(**pct.from_laspy(las), precision=0.001)``.

    Gives what pct-enc reads from a LAS file: the scaled positions (float64), intensity,
    classification, returns, classification flags (bit 0 synthetic, 1 key point, 2 withheld,
    3 overlap in point formats 6-10), colour when the point format has it, and the header fields
    and VLRs (``las``). The points' other attributes (GPS time, scan angle, user data, point
    source, extra bytes) are not carried (``pct.encode_file`` of the LAS file keeps them, as
    pct-enc does); encode() says so in a PctWarning. It also records ``source_format="las"``.
    """
    h = las.header
    fmt = h.point_format.id
    extended = fmt >= 6
    flags = (
        np.asarray(las.synthetic, dtype=np.uint8)
        | (np.asarray(las.key_point, dtype=np.uint8) << 1)
        | (np.asarray(las.withheld, dtype=np.uint8) << 2)
    )
    if extended:
        flags |= np.asarray(las.overlap, dtype=np.uint8) << 3
    dims = set(las.point_format.dimension_names)
    colour = None
    if {"red", "green", "blue"} <= dims:
        colour = np.column_stack((las.red, las.green, las.blue)).astype(np.uint16, copy=False)
    created = h.creation_date
    evlrs = getattr(h, "evlrs", None) or []
    return {
        "xyz": np.column_stack((np.asarray(las.x), np.asarray(las.y), np.asarray(las.z))),
        "intensity": np.asarray(las.intensity, dtype=np.float32),
        "classification": np.asarray(las.classification, dtype=np.uint8),
        "returns": np.column_stack((las.return_number, las.number_of_returns)).astype(np.uint8),
        "flags": flags.astype(np.uint8, copy=False),
        "colour": colour,
        "las": {
            "version": (h.version.major, h.version.minor),
            "point_format": fmt,
            "scale": tuple(float(s) for s in h.scales),
            "offset": tuple(float(o) for o in h.offsets),
            "file_source_id": int(h.file_source_id),
            "global_encoding": int(h.global_encoding.value),
            "guid": h.uuid.bytes_le,
            "system_identifier": _text(h.system_identifier),
            "generating_software": _text(h.generating_software),
            "creation": None if created is None else (created.timetuple().tm_yday, created.year),
            "vlrs": [_vlr(v) for v in h.vlrs],
            "evlrs": [_vlr(v) for v in evlrs],
        },
        "source_format": "las",
    }


def _text(s: Any) -> str:
    return s.decode("ascii", "replace").rstrip("\0") if isinstance(s, bytes) else str(s)


def _vlr(v: Any) -> Dict[str, Any]:
    return {
        "user_id": v.user_id,
        "record_id": int(v.record_id),
        "description": _text(v.description),
        "data": bytes(v.record_data_bytes()),
    }


def to_laspy(cloud: Dict[str, Any]) -> Any:
    """A ``laspy.LasData`` of a decoded cloud (the dict :func:`pct.decode` returns), as pct-dec
    writes a LAS file: with the source's header fields and VLRs when the file kept them, else LAS
    1.2 point format 0 (2 with colour; 1.4 format 6 or 7 when classes, returns or flags need it)
    at millimetre scale with the offset at the floor of the minimum, and reflectances in [0, 1]
    written as round(r x 65535). LAS stores coordinates as integers of the scale: positions are
    rounded to it.
    """
    import laspy

    xyz = np.asarray(cloud["xyz"], dtype=np.float64)
    classification = cloud.get("classification")
    returns = cloud.get("returns")
    flags = cloud.get("flags")
    colour = cloud.get("colour")
    meta = cloud.get("las")
    if meta is not None:
        header = laspy.LasHeader(
            version=f"{meta['version'][0]}.{meta['version'][1]}", point_format=meta["point_format"]
        )
        header.scales = np.array(meta["scale"], dtype=np.float64)
        header.offsets = np.array(meta["offset"], dtype=np.float64)
        header.file_source_id = meta["file_source_id"]
        header.global_encoding.value = meta["global_encoding"]
        header.uuid = uuid.UUID(bytes_le=bytes(meta["guid"]))
        header.system_identifier = meta["system_identifier"]
        header.generating_software = meta["generating_software"]
        day_year = meta.get("creation")
        header.creation_date = (
            None
            if day_year is None
            else datetime.date(day_year[1], 1, 1) + datetime.timedelta(days=day_year[0] - 1)
        )
        for v in meta["vlrs"]:
            if not _describes_points(v):
                header.vlrs.append(laspy.VLR(v["user_id"], v["record_id"], v["description"], v["data"]))
    else:
        wide = (
            (classification is not None and bool(np.any(classification > 31)))
            or (returns is not None and bool(np.any(returns > 7)))
            or (flags is not None and bool(np.any(flags & 8)))
        )
        point_format = {(False, False): 0, (False, True): 2, (True, False): 6, (True, True): 7}[
            (wide, colour is not None)
        ]
        header = laspy.LasHeader(version="1.4" if wide else "1.2", point_format=point_format)
        header.scales = np.array([0.001, 0.001, 0.001])
        header.offsets = np.floor(xyz.min(axis=0)) if len(xyz) else np.zeros(3)
        header.system_identifier = "OTHER"
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    intensity = cloud.get("intensity")
    if intensity is not None:
        intensity = np.asarray(intensity, dtype=np.float32)
        if meta is None and bool(np.all((intensity >= 0) & (intensity <= 1))):
            # pct-dec's rule for a source that is not LAS: reflectances in [0, 1] become
            # round(r x 65535), so 0.00..0.99 stay distinct instead of becoming 0 and 1.
            intensity = intensity * np.float32(65535)
        las.intensity = np.clip(_round_half_away(intensity), 0, 65535).astype(np.uint16)
    if classification is not None:
        las.classification = classification
    if returns is not None:
        las.return_number = returns[:, 0]
        las.number_of_returns = returns[:, 1]
    if flags is not None:
        las.synthetic = (flags & 1) != 0
        las.key_point = (flags & 2) != 0
        las.withheld = (flags & 4) != 0
        if header.point_format.id >= 6:
            las.overlap = (flags & 8) != 0
    if colour is not None and {"red", "green", "blue"} <= set(header.point_format.dimension_names):
        las.red, las.green, las.blue = colour[:, 0], colour[:, 1], colour[:, 2]
    return las


def _round_half_away(x: np.ndarray) -> np.ndarray:
    """Rounds as Rust's f32::round does (halves away from zero), not as numpy's rint (halves to
    even). The fraction a - floor(a) is exact in floating point."""
    a = np.abs(x)
    whole = np.floor(a)
    return np.copysign(whole + (a - whole >= 0.5), x)


def _describes_points(v: Dict[str, Any]) -> bool:
    """VLRs that describe the source's point records rather than its data (the LASzip and
    extra-bytes VLRs), which pct-dec does not copy either."""
    return (v["user_id"] == "laszip encoded" and v["record_id"] == 22204) or (
        v["user_id"] == "LASF_Spec" and v["record_id"] == 4
    ) or v["user_id"] == "copc"
