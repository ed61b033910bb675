"""encode_file / decode_file: byte identity with pct-enc / pct-dec on every fixture format, the
same error messages, atomic outputs; and the laspy interop."""

import os
import warnings

import numpy as np
import pytest

import pct
from conftest import INPUTS, TESTDATA, run


@pytest.mark.parametrize("src", INPUTS, ids=lambda p: p.name)
@pytest.mark.parametrize("options", [{}, {"precision": 0.1, "merge_duplicates": True}], ids=["defaults", "merged"])
def test_encode_file_is_byte_identical_to_pct_enc(tmp_path, pct_enc, src, options):
    flags = []
    if options:
        flags = ["--precision", str(options["precision"]), "--merge-duplicates"]
    run(pct_enc, src, "-o", tmp_path / "cli.pct", "-q", *flags)
    # What pct-enc says on stderr, Python says as a PctWarning: the LAS fields kept, or a sweep
    # coded in its sensor's order (the HDL-32E fixture at the default step).
    if src.suffix in (".las", ".laz"):
        said = pytest.warns()
    elif src.name == "hdl32e_head4000.ply" and not options:
        said = pytest.warns(match="sensor's order")
    else:
        said = _no_warning()
    with said:
        r = pct.encode_file(src, tmp_path / "py.pct", **options)
    assert (tmp_path / "py.pct").read_bytes() == (tmp_path / "cli.pct").read_bytes()
    assert r["bytes"] == os.path.getsize(tmp_path / "py.pct") and r["points"] > 0
    assert r["bytes_in"] == os.path.getsize(src)


class _no_warning:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("error", pct.PctWarning)

    def __exit__(self, *a):
        self._w.__exit__(*a)


def test_encode_file_into_a_directory_names_the_output_as_pct_enc(tmp_path):
    r = pct.encode_file(TESTDATA / "pcd" / "bun0.pcd", str(tmp_path / "out") + "/")
    assert r["output"] == tmp_path / "out" / "bun0.pct" or str(r["output"]) == str(tmp_path / "out" / "bun0.pct")
    assert (tmp_path / "out" / "bun0.pct").is_file()


@pytest.mark.parametrize("ext", ["ply", "bin", "pcd", "las", "laz"])
def test_decode_file_is_byte_identical_to_pct_dec(tmp_path, pct_dec, ext):
    src = TESTDATA / "las" / "1.2-with-color.las"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pct.PctWarning)
        pct.encode_file(src, tmp_path / "a.pct")
        r = pct.decode_file(tmp_path / "a.pct", tmp_path / f"py.{ext}")
    run(pct_dec, tmp_path / "a.pct", "-o", tmp_path / f"cli.{ext}")
    assert (tmp_path / f"py.{ext}").read_bytes() == (tmp_path / f"cli.{ext}").read_bytes()
    assert r["points"] == 1065


def test_decode_file_notes_what_the_format_cannot_hold(tmp_path):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pct.PctWarning)
        pct.encode_file(TESTDATA / "las" / "1.2-with-color.las", tmp_path / "a.pct")
    with pytest.warns(pct.PctWarning) as notes:
        pct.decode_file(tmp_path / "a.pct", tmp_path / "a.bin")
    said = " ".join(str(n.message) for n in notes)
    assert "KITTI .bin has no colour field" in said and "classes and returns are not written" in said


def cli_error(proc):
    """The message after `pct-xxx: error: ` on the tool's stderr."""
    lines = [l for l in proc.stderr.splitlines() if ": error: " in l]
    assert proc.returncode != 0 and lines, proc.stderr
    return lines[0].split(": error: ", 1)[1]


def test_missing_input_raises_file_not_found_with_the_cli_message(tmp_path, pct_enc):
    missing = tmp_path / "nope.bin"
    with pytest.raises(FileNotFoundError) as e:
        pct.encode_file(missing, tmp_path / "x.pct")
    assert e.value.strerror == cli_error(run(pct_enc, missing, "-o", tmp_path / "y.pct", check=False))
    assert not (tmp_path / "x.pct").exists()


def test_existing_output_raises_file_exists_and_is_left_alone(tmp_path, pct_enc):
    out = tmp_path / "x.pct"
    out.write_bytes(b"keep me")
    src = TESTDATA / "pcd" / "bun0.pcd"
    with pytest.raises(FileExistsError) as e:
        pct.encode_file(src, out)
    cli = cli_error(run(pct_enc, src, "-o", out, check=False))
    assert cli == f"{out}: already exists (pass --force to overwrite)"
    assert e.value.strerror == f"{out}: already exists (pass force=True to overwrite)"
    assert out.read_bytes() == b"keep me"
    pct.encode_file(src, out, force=True)
    assert out.read_bytes().startswith(b"\x89PCT")


def test_malformed_input_raises_value_error_with_the_cli_message_and_writes_nothing(tmp_path, pct_enc):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n\0\0")
    with pytest.raises(ValueError) as e:
        pct.encode_file(bad, tmp_path / "x.pct")
    assert str(e.value) == cli_error(run(pct_enc, bad, "-o", tmp_path / "y.pct", check=False))
    assert not (tmp_path / "x.pct").exists() and not (tmp_path / "y.pct").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.ply"], "no temporary file left behind"


def test_corrupt_pct_raises_value_error_with_the_cli_message(tmp_path, pct_dec):
    good = tmp_path / "a.pct"
    pct.encode_file(TESTDATA / "pcd" / "bun0.pcd", good)
    data = bytearray(good.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "bad.pct"
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError) as e:
        pct.decode_file(bad, tmp_path / "x.ply")
    assert str(e.value) == cli_error(run(pct_dec, bad, "-o", tmp_path / "y.ply", check=False))
    assert not (tmp_path / "x.ply").exists()
    with pytest.raises(ValueError):
        pct.decode(bytes(data))


def test_unknown_format_names_are_value_errors(tmp_path):
    with pytest.raises(ValueError, match=r"--format \"xyz\": unknown format"):
        pct.encode_file(TESTDATA / "pcd" / "bun0.pcd", tmp_path / "x.pct", format="xyz")
    pct.encode_file(TESTDATA / "pcd" / "bun0.pcd", tmp_path / "x.pct")
    with pytest.raises(ValueError, match="cannot tell the output format"):
        pct.decode_file(tmp_path / "x.pct", tmp_path / "x.txt")


def test_info_of_a_path_and_of_its_bytes_agree(tmp_path):
    pct.encode_file(TESTDATA / "ply" / "hdl32e_head4000.ply", tmp_path / "x.pct")
    a, b = pct.info(tmp_path / "x.pct"), pct.info((tmp_path / "x.pct").read_bytes())
    assert a == b and a["points"] == 4000 and a["source_format"] == "PLY"
    with pytest.raises(FileNotFoundError):
        pct.info(tmp_path / "missing.pct")


laspy = pytest.importorskip("laspy")


def test_from_laspy_encodes_as_pct_enc_encodes_the_las_file(tmp_path, pct_enc):
    src = TESTDATA / "las" / "1.2-with-color.las"
    # from_laspy carries no LAS point fields beyond the ones below, so compare with a file
    # that has none either: format 1.7, the last before them.
    run(pct_enc, src, "-o", tmp_path / "cli.pct", "-q", "--precision", "0.001", "--max-version", "1.7")
    with pytest.warns(pct.PctWarning, match="GPS time"):
        data = pct.encode(**pct.from_laspy(laspy.read(src)), precision=0.001, max_version="1.7")
    assert data == (tmp_path / "cli.pct").read_bytes()


def test_encode_file_codes_a_las_tile_at_its_own_scale_by_default_and_exactly(tmp_path):
    src = TESTDATA / "las" / "1.2-with-color.las"
    with pytest.warns(pct.PctWarning, match="own scale"):
        pct.encode_file(src, tmp_path / "a.pct")
    source = laspy.read(src)
    assert pct.info(tmp_path / "a.pct")["precision"] == pytest.approx(min(source.header.scales))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pct.PctWarning)
        pct.decode_file(tmp_path / "a.pct", tmp_path / "a.las")
    back = laspy.read(tmp_path / "a.las")
    names = [d for d in ("X", "Y", "Z", "intensity", "gps_time") if d in source.point_format.dimension_names]
    key = lambda las: sorted(zip(*(np.asarray(las[d]).tolist() for d in names)))
    assert key(back) == key(source)


def test_to_laspy_gives_what_pct_dec_writes(tmp_path, pct_dec):
    src = TESTDATA / "las" / "1.2-with-color.las"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pct.PctWarning)
        pct.encode_file(src, tmp_path / "a.pct", precision=0.001)
    las = pct.to_laspy(pct.decode((tmp_path / "a.pct").read_bytes()))
    run(pct_dec, tmp_path / "a.pct", "-o", tmp_path / "cli.las")
    cli = laspy.read(tmp_path / "cli.las")
    assert las.header.point_format.id == cli.header.point_format.id == 3
    assert np.allclose(las.header.scales, cli.header.scales) and np.allclose(las.header.offsets, cli.header.offsets)
    for dim in ("X", "Y", "Z", "intensity", "classification", "return_number", "number_of_returns", "red", "green", "blue"):
        assert np.array_equal(np.asarray(las[dim]), np.asarray(cli[dim])), dim
    las.write(tmp_path / "py.las")
    assert len(laspy.read(tmp_path / "py.las").points) == 1065


def test_an_output_in_a_missing_directory_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        pct.encode_file(TESTDATA / "pcd" / "bun0.pcd", tmp_path / "missing" / "x.pct")


def test_to_laspy_scales_reflectances_as_pct_dec_does(tmp_path, pct_dec):
    a = np.fromfile(TESTDATA / "ouster-os0-32.bin", dtype="<f4").reshape(-1, 4)
    reflectance = (a[:, 3] / 255.0).astype(np.float32)  # KITTI-style, in [0, 1]
    (tmp_path / "a.pct").write_bytes(pct.encode(a[:, :3], reflectance, 0.01, source_format="kitti"))
    las = pct.to_laspy(pct.decode((tmp_path / "a.pct").read_bytes()))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run(pct_dec, tmp_path / "a.pct", "-o", tmp_path / "cli.las", "-q")
    cli = laspy.read(tmp_path / "cli.las")
    assert np.asarray(cli.intensity).max() > 255, "pct-dec rescaled the reflectances"
    for dim in ("X", "Y", "Z", "intensity"):
        assert np.array_equal(np.asarray(las[dim]), np.asarray(cli[dim])), dim
