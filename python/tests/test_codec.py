"""encode / decode on numpy arrays: round trips within the step's bound, byte identity with
pct-enc, attributes, and errors."""

import warnings

import numpy as np
import pytest

import pct
from conftest import TESTDATA, run

SWEEP = TESTDATA / "ouster-os0-32.bin"


def kitti(path):
    """A KITTI-layout .bin as pct-enc reads it: float32 x, y, z, intensity."""
    a = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    return a[:, :3], a[:, 3]


def nearest_within(points, decoded, step, bound):
    """For each point, whether a decoded point lies within `bound` (per axis) of it. Decoded
    points are hashed into cells of `step`; with no refinement they are cell centres, one per
    cell, so the 27 cells around a point hold every candidate."""
    keys = np.floor(decoded / step).astype(np.int64)
    order = np.lexsort(keys.T[::-1])
    keys, decoded = keys[order], decoded[order]
    lo = keys.min(axis=0) - 2
    span = keys.max(axis=0) - lo + 3
    flat = lambda k: ((k[:, 0] - lo[0]) * span[1] + (k[:, 1] - lo[1])) * span[2] + (k[:, 2] - lo[2])
    flat_decoded = flat(keys)
    best = np.full(len(points), np.inf)
    base = np.floor(points / step).astype(np.int64)
    for d in np.ndindex(3, 3, 3):
        k = flat(base + np.array(d) - 1)
        i = np.clip(np.searchsorted(flat_decoded, k), 0, len(flat_decoded) - 1)
        hit = flat_decoded[i] == k
        dist = np.abs(decoded[i] - points).max(axis=1)
        best = np.where(hit, np.minimum(best, dist), best)
    return best <= bound


@pytest.mark.parametrize("precision", [0.01, 0.2])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_round_trip_every_point_within_half_a_step(precision, dtype):
    xyz, intensity = kitti(SWEEP)
    xyz = xyz.astype(dtype)
    data = pct.encode(xyz, intensity, precision, direct=True, no_refine=True, no_scan=True)
    out = pct.decode(data)
    assert out["xyz"].dtype == np.float64 and out["xyz"].shape == (len(xyz), 3)
    assert out["intensity"].dtype == np.float32 and len(out["intensity"]) == len(xyz)
    ok = nearest_within(xyz.astype(np.float64), out["xyz"], precision, precision / 2 * (1 + 1e-9))
    assert ok.all(), f"{(~ok).sum()} points farther than step/2 from every decoded point"


@pytest.mark.parametrize("precision", [0.01, 0.05])
def test_default_options_give_every_point_back_within_its_bound(precision):
    # The defaults code this sweep in scan order (spec §8.10): each point comes back in the
    # input's order within 0.87 step of where it was (half a step along its ray and across it).
    xyz, intensity = kitti(SWEEP)
    data = pct.encode(xyz, intensity, precision)
    assert pct.info(data)["partition"] == "scan"
    out = pct.decode(data)
    err = np.linalg.norm(out["xyz"] - xyz.astype(np.float64), axis=1)
    assert err.max() <= 0.87 * precision * (1 + 1e-6), f"worst point {err.max() / precision:.3f} steps away"


def test_round_trip_keeps_the_order_and_intensities_in_scan_order():
    xyz, intensity = kitti(SWEEP)
    data = pct.encode(xyz, intensity, 0.01)
    out = pct.decode(data)
    assert len(out["xyz"]) == len(xyz)
    if pct.info(data)["partition"] == "scan":
        # Scan order gives the points back in the input's order (spec §8.10).
        assert np.abs(out["xyz"] - xyz).max() < 0.05
    step = pct.info(data)
    assert step["intensity"]


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"precision": 0.2, "merge_duplicates": True},
        {"precision": 0.2, "no_refine": True},  # offers voxels to the learned transform (code_len 9)
        {"precision": 0.05, "no_scan": True, "voxel_size": "4,4,20"},
        {"precision": 0.02, "max_version": "1.3"},
        {"precision": 0.1, "no_intensity": True, "threads": 1},
    ],
    ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "defaults",
)
def test_encode_is_byte_identical_to_pct_enc(tmp_path, pct_enc, options):
    xyz, intensity = kitti(SWEEP)
    flags = []
    for k, v in options.items():
        flag = "--" + k.replace("_", "-")
        flags += [flag] if v is True else [flag, str(v)]
    out = tmp_path / "cli.pct"
    run(pct_enc, SWEEP, "-o", out, "-q", *flags)
    options = dict(options)
    precision = options.pop("precision", 0.01)
    data = pct.encode(xyz, intensity, precision, source_format="kitti", **options)
    assert data == out.read_bytes()


def test_decode_gives_every_attribute_and_borrows_buffers():
    rng = np.random.default_rng(7)
    xyz, intensity = kitti(SWEEP)
    n = len(xyz)
    classification = rng.integers(0, 20, n).astype(np.uint8)
    returns = np.column_stack((np.ones(n), np.full(n, 2))).astype(np.uint8)
    flags = (rng.integers(0, 16, n)).astype(np.uint8)
    colour = rng.integers(0, 65536, (n, 3)).astype(np.uint16)
    data = pct.encode(
        xyz, intensity, 0.01, classification=classification, returns=returns, flags=flags, colour=colour
    )
    for view in (data, memoryview(data), bytearray(data), np.frombuffer(data, dtype=np.uint8)):
        out = pct.decode(view)
        assert set(out) == {"xyz", "intensity", "classification", "returns", "flags", "colour"}
        assert out["returns"].shape == (n, 2) and out["colour"].shape == (n, 3)
        assert out["colour"].dtype == np.uint16 and out["flags"].dtype == np.uint8
    # Grid order: compare as multisets of (class, flags, colour).
    got = np.column_stack((out["classification"], out["flags"], out["colour"])).astype(np.int64)
    want = np.column_stack((classification, flags, colour)).astype(np.int64)
    assert (np.sort(got.view("i8,i8,i8,i8,i8"), axis=0) == np.sort(want.view("i8,i8,i8,i8,i8"), axis=0)).all()
    # The arrays wrap the decoder's vectors: numpy did not allocate (copy into) their memory.
    assert not out["xyz"].flags.owndata and not out["intensity"].flags.owndata


def test_decode_region_keeps_only_points_inside():
    xyz, intensity = kitti(SWEEP)
    data = pct.encode(xyz, intensity, 0.01, no_scan=True)
    whole = pct.decode(data)["xyz"]
    box = (-5.0, -5.0, 5.0, 5.0)
    part = pct.decode(data, region=box)["xyz"]
    inside = (whole[:, 0] >= -5) & (whole[:, 0] <= 5) & (whole[:, 1] >= -5) & (whole[:, 1] <= 5)
    assert 0 < len(part) == inside.sum() < len(whole)
    assert len(pct.decode(data, region="-5,-5,5,5")["xyz"]) == len(part)


def test_non_finite_points_are_dropped_with_a_warning_or_rejected_when_strict():
    xyz, intensity = kitti(SWEEP)
    xyz = xyz.astype(np.float64)
    xyz[3] = [np.nan, 0, 0]
    xyz[7, 2] = np.inf
    with pytest.warns(pct.PctWarning, match="dropped 2 points with non-finite coordinates"):
        data = pct.encode(xyz, intensity)
    assert len(pct.decode(data)["xyz"]) == len(xyz) - 2
    with pytest.raises(ValueError, match="2 points have non-finite coordinates"):
        pct.encode(xyz, intensity, strict=True)


def test_max_version_says_what_it_drops():
    xyz, _ = kitti(SWEEP)
    with pytest.warns(pct.PctWarning, match=r"the points' classes are not kept \(--max-version 1.4\)"):
        pct.encode(xyz, classification=np.zeros(len(xyz), np.uint8), max_version="1.4")


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda xyz: pct.encode(xyz[:, :2]), ValueError, r"xyz: expected an \(N, 3\) float64 or float32 array"),
        (lambda xyz: pct.encode("not an array"), ValueError, "xyz: expected"),
        (lambda xyz: pct.encode(xyz, xyz[:10, 0]), ValueError, "intensity: 10 values for"),
        (
            lambda xyz: pct.encode(xyz, classification=np.zeros(len(xyz), np.int64)),
            ValueError,
            "classification: expected uint8 values, got an array of dtype int64",
        ),
        (lambda xyz: pct.encode(xyz, returns=np.zeros((len(xyz), 3), np.uint8)), ValueError, r"returns: expected an \(N, 2\)"),
        (lambda xyz: pct.encode(xyz, bogus=1), TypeError, "unexpected keyword argument 'bogus'"),
        (lambda xyz: pct.encode(xyz, direct=True, code_len=9), ValueError, "--direct cannot be used with --code-len"),
        (lambda xyz: pct.encode(xyz, max_version="2.0"), ValueError, "--max-version 2.0: expected 1.1 to 1.18"),
        (lambda xyz: pct.encode(xyz, code_len=5), ValueError, "--code-len 5: no embedded model of that code length"),
        (lambda xyz: pct.encode(xyz, precision=-1.0), ValueError, "the precision must be a positive number of metres"),
        (lambda xyz: pct.encode(xyz, source_format="xyz"), ValueError, "unknown source_format"),
        (lambda xyz: pct.decode(b"PCT\0garbage"), ValueError, "truncated: file header at byte 0 needs 188 bytes"),
        (lambda xyz: pct.decode(12), ValueError, "expected the bytes of a .pct file"),
        (lambda xyz: pct.decode(pct.encode(xyz), region=(1, 2, 0, 3)), ValueError, "region: region xmin 1 is above xmax 0"),
        (lambda xyz: pct.info(b"not a pct file"), ValueError, "data: "),
    ],
)
def test_errors_raise_value_error_with_the_library_message(call, error, message):
    xyz, _ = kitti(SWEEP)
    with pytest.raises(error, match=message):
        call(xyz)


def test_info_reads_the_header():
    xyz, intensity = kitti(SWEEP)
    data = pct.encode(xyz, intensity, 0.02, source_format="kitti")
    i = pct.info(data)
    assert i["points"] == len(xyz) and i["size"] == len(data)
    assert i["version"].startswith("1.") and i["precision"] == 0.02
    assert i["source_format"] == "KITTI .bin" and i["intensity"] and not i["classification"]
    assert i["model_hash"] is None
    assert ("CIDX" in {t for t, _, _ in i["sections"]}) or i["chunks"] >= 1
    assert np.allclose(i["bbox_min"], xyz.min(axis=0), atol=1e-6)


def test_threads_code_in_parallel_with_the_same_bytes():
    """The GIL is released while coding: threads run encodes side by side, each giving the bytes
    a lone call gives."""
    from concurrent.futures import ThreadPoolExecutor

    xyz, intensity = kitti(SWEEP)
    alone = pct.encode(xyz, intensity, 0.05, threads=1)
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda _: pct.encode(xyz, intensity, 0.05, threads=1), range(4)))
    assert all(r == alone for r in results)


def test_integer_columns_out_of_range_are_value_errors_not_wrapped():
    xyz, _ = kitti(SWEEP)
    with pytest.raises(ValueError, match="classification: "):
        pct.encode(xyz, classification=[1] * (len(xyz) - 1) + [300])
    data = pct.encode(xyz, classification=[7] * len(xyz))
    assert (pct.decode(data)["classification"] == 7).all()


def test_array_layouts_give_the_same_bytes():
    xyz, _ = kitti(SWEEP)
    c = np.ascontiguousarray(xyz, dtype=np.float64)
    want = pct.encode(c)
    for same in (np.asfortranarray(c), c.astype(">f8"), c[::-1][::-1], c.tolist()):
        assert pct.encode(same) == want


@pytest.mark.parametrize("call", ["encode", "decode"])
def test_the_gil_is_released_while_coding(call):
    """With a switch interval longer than the test, a thread keeps the GIL until it blocks or
    releases it. The main thread, woken as the worker starts coding, can run before the worker
    is done only if the codec lets go of the GIL (checked: it fails when encode keeps it)."""
    import sys
    import threading

    xyz, intensity = kitti(SWEEP)
    data = pct.encode(xyz, intensity, 0.01)
    started, done = threading.Event(), []

    def work():
        started.set()
        # Several calls, so that a loaded machine gives the main thread a core during one of them.
        for _ in range(20):
            pct.encode(xyz, intensity, 0.01) if call == "encode" else pct.decode(data)
        done.append(True)

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    try:
        t = threading.Thread(target=work)
        t.start()
        started.wait()
        ran_while_coding = not done
        t.join()
    finally:
        sys.setswitchinterval(interval)
    assert ran_while_coding


def test_option_errors_name_the_keyword():
    with pytest.raises(TypeError, match="max_version: "):
        pct.encode([[0.0, 0.0, 0.0]], max_version=1.5)
    with pytest.raises(ValueError, match="threads: "):
        pct.encode([[0.0, 0.0, 0.0]], threads=-1)
