#!/usr/bin/env python3
"""Writes the seed corpus of every fuzz target into fuzz/corpus/<target>/.

Seeds are tiny valid inputs of each layer (so the fuzzer starts inside the format) plus the small
real fixtures of testdata/ cut to a few KB. The .pct seeds are made by the release pct-enc binary,
so run `cargo build --release` first. Re-run after a format change; commit the result.
"""
import math, os, struct, subprocess, sys, random

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORPUS = os.path.join(ROOT, "fuzz", "corpus")
TARGET = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))
ENC = os.path.join(TARGET, "release", "pct-enc")
rng = random.Random(1)

def put(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)

def kitti(n, spread=20.0):
    return b"".join(struct.pack("<4f", rng.uniform(-spread, spread), rng.uniform(-spread, spread),
                                rng.uniform(-2, 2), rng.random()) for _ in range(n))

# KITTI .bin
put("read_kitti", "empty", b"")
put("read_kitti", "one", kitti(1))
put("read_kitti", "ten", kitti(10))
put("read_kitti", "nan", struct.pack("<4f", float("nan"), 0, 0, 0) + kitti(2))
put("read_kitti", "odd-size", kitti(2)[:-3])

# PLY
def ply(fmt, n, props=("float x", "float y", "float z", "float intensity"), extra=""):
    head = "ply\nformat %s 1.0\ncomment seed\n%selement vertex %d\n" % (fmt, extra, n)
    head += "".join("property %s\n" % p for p in props) + "end_header\n"
    pts = [(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-1, 1), rng.random()) for _ in range(n)]
    if fmt == "ascii":
        body = "".join("%g %g %g %g\n" % p for p in pts).encode()
    else:
        e = "<" if fmt == "binary_little_endian" else ">"
        body = b"".join(struct.pack(e + "4f", *p) for p in pts)
    return head.encode() + body
put("read_ply", "ascii", ply("ascii", 5))
put("read_ply", "le", ply("binary_little_endian", 5))
put("read_ply", "be", ply("binary_big_endian", 5))
put("read_ply", "double", b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nproperty list uchar int idx\nend_header\n"
    + struct.pack("<3dBBi", 1, 2, 3, 4, 1, 7) + struct.pack("<3dBBii", 5, 6, 7, 8, 2, 1, 2))
put("read_ply", "classes", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar intensity\nproperty uchar classification\nend_header\n1 2 3 4 2\n5 6 7 8 6\n0 0 0 1 12\n")
put("read_ply", "colour", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n1 2 3 255 0 7\n5 6 7 8 6 9\n0 0 0 1 12 200\n")
put("read_ply", "face-first", b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n3 0 1 1\n1 2 3\n4 5 6\n")
with open(os.path.join(ROOT, "testdata/ply/hdl32e_head4000.ply"), "rb") as f:
    data = f.read()
hdr_end = data.index(b"end_header\n") + len(b"end_header\n")
put("read_ply", "hdl32e-head", data[:hdr_end].replace(b"element vertex 4000", b"element vertex 64") + data[hdr_end:hdr_end + 64 * 16])

# PCD
def pcd(data_kind, n):
    head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
            "WIDTH %d\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS %d\nDATA %s\n" % (n, n, data_kind))
    pts = [(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-1, 1), rng.random()) for _ in range(n)]
    if data_kind == "ascii":
        return head.encode() + "".join("%g %g %g %g\n" % p for p in pts).encode()
    body = b"".join(struct.pack("<4f", *p) for p in pts)
    if data_kind == "binary":
        return head.encode() + body
    # binary_compressed: column-major, LZF with literal runs only (valid LZF).
    cols = b"".join(b"".join(struct.pack("<f", p[i]) for p in pts) for i in range(4))
    lzf = b""
    for i in range(0, len(cols), 32):
        run = cols[i:i + 32]
        lzf += bytes([len(run) - 1]) + run
    return head.encode() + struct.pack("<II", len(lzf), len(cols)) + lzf
for kind in ("ascii", "binary", "binary_compressed"):
    put("read_pcd", kind, pcd(kind, 6))
put("read_pcd", "rgb-float", b"VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n"
    + struct.pack("<3fI", 1, 2, 3, 0xff102030) + struct.pack("<3fI", 4, 5, 6, 0xff80ff00))
put("read_pcd", "ints", b"VERSION 0.7\nFIELDS x y z rgb\nSIZE 2 2 2 4\nTYPE I I I U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3 4\n5 6 7 8\n")

# LAS / LAZ: the real fixtures cut to their header + a few points for LAS; LAZ whole is 200 KB, so
# seed LAZ with a small file written by pct-dec instead.
with open(os.path.join(ROOT, "testdata/las/1.2-with-color.las"), "rb") as f:
    las = bytearray(f.read())
offset_to_points = struct.unpack_from("<I", las, 96)[0]
rec_len = struct.unpack_from("<H", las, 105)[0]
n = 8
struct.pack_into("<I", las, 107, n)
put("read_las", "las12-pf3", bytes(las[:offset_to_points + n * rec_len]))

# .pct seeds from pct-enc, plus LAS/LAZ written by pct-dec.
tmp = os.path.join(CORPUS, ".tmp-seeds")
os.makedirs(tmp, exist_ok=True)
def enc(name, points, *args):
    src = os.path.join(tmp, name + ".bin")
    with open(src, "wb") as f:
        f.write(points)
    out = os.path.join(tmp, name + ".pct")
    subprocess.run([ENC, src, "-o", out, "--force", "-q", *args], check=True)
    with open(out, "rb") as f:
        return f.read()
seeds = {
    "empty": enc("empty", b""),
    "one": enc("one", kitti(1)),
    "small": enc("small", kitti(40, 3.0), "--precision", "0.05"),
    "dups": enc("dups", kitti(3) * 4, "--precision", "0.1"),
    "nointensity": enc("noint", kitti(30, 2.0), "--no-intensity", "--voxel-size", "0.5"),
    "fine": enc("fine", kitti(25, 1.0), "--precision", "0.001"),
}
# Scan order (spec §8.10): two rings of a spinning sensor at the origin, at 1 cm.
ring = b""
for i in range(240):
    a, r = 0.026 * (i % 120), 7.0 + (i % 11) * 0.03
    ring += struct.pack("<4f", r * math.cos(a), r * math.sin(a), -1.6 if i < 120 else 0.2, (i * 7) % 50)
seeds["scan"] = enc("scan", ring, "--precision", "0.01")
assert seeds["scan"][36] == 1, "the scan seed is in scan order"
# A LAS-sourced .pct carries LASM.
las_src = os.path.join(tmp, "src.las")
with open(las_src, "wb") as f:
    f.write(bytes(las[:offset_to_points + n * rec_len]))
subprocess.run([ENC, las_src, "-o", os.path.join(tmp, "las.pct"), "--force", "-q"], check=True)
with open(os.path.join(tmp, "las.pct"), "rb") as f:
    seeds["from-las"] = f.read()
DEC = ENC.replace("pct-enc", "pct-dec")
subprocess.run([DEC, os.path.join(tmp, "small.pct"), "-o", os.path.join(tmp, "small.laz"), "--force"], check=True)
with open(os.path.join(tmp, "small.laz"), "rb") as f:
    put("read_las", "small-laz", f.read())
# Learned voxels (spec §8.5): a tilted plane, dense enough that pct-enc's default model at 20 cm
# takes some voxels (check with pct-info: "learned: N").
prng = random.Random(2)
plane = b""
for _ in range(400):
    x, y = prng.uniform(0, 3), prng.uniform(0, 3)
    plane += struct.pack("<4f", x, y, 0.3 * x + 0.1 * y + prng.uniform(0, 0.02), prng.random())
seeds["learned"] = enc("learned", plane, "--precision", "0.2")
# Colours (spec §8.9), 8-bit (a PLY source) and 16-bit (a LAS source with colours).
def coloured_ply(n, bits):
    t = "uchar" if bits == 8 else "ushort"
    head = ("ply\nformat ascii 1.0\nelement vertex %d\nproperty float x\nproperty float y\nproperty float z\n"
            "property %s red\nproperty %s green\nproperty %s blue\nend_header\n" % (n, t, t, t))
    top = (1 << bits) - 1
    return (head + "".join("%g %g %g %d %d %d\n" % (rng.uniform(0, 2), rng.uniform(0, 2), rng.uniform(0, 1),
            rng.randrange(top + 1), rng.randrange(top + 1), rng.randrange(top + 1)) for _ in range(n))).encode()
for bits in (8, 16):
    src = os.path.join(tmp, "colour%d.ply" % bits)
    with open(src, "wb") as f:
        f.write(coloured_ply(30, bits))
    out = os.path.join(tmp, "colour%d.pct" % bits)
    subprocess.run([ENC, src, "-o", out, "--force", "-q", "--precision", "0.05"], check=True)
    with open(out, "rb") as f:
        seeds["colour%d" % bits] = f.read()
for t in ("container", "decode", "differential"):
    for name, data in seeds.items():
        put(t, name, data)
# The entropy decoder sees chunk payloads: take the bytes after the last section header.
for name in ("small", "dups", "fine"):
    put("entropy", name, seeds[name][-200:])
put("entropy", "zeros", bytes(64))
put("entropy", "ones", bytes([0xFF]) * 64)
for i in range(4):
    put("roundtrip", "r%d" % i, bytes(rng.randrange(256) for _ in range(3 + 7 * (1 + 9 * i))))
# Byte 2 = 6 + 12 i: with classes (spec §8.6), not merged; with returns (§8.7) for i = 1.
for i in range(3):
    put("roundtrip", "classes%d" % i, bytes([rng.randrange(256), rng.randrange(256), 6 + 12 * i])
        + bytes(rng.randrange(256) for _ in range(7 * (5 + 20 * i))))
# Byte 0 = 5 or 10: 8-bit or 16-bit colours (spec §8.9).
for i, b0 in enumerate((5, 10)):
    put("roundtrip", "colour%d" % i, bytes([b0, rng.randrange(256), 6]) + bytes(rng.randrange(256) for _ in range(7 * 30)))
for f in os.listdir(tmp):
    os.remove(os.path.join(tmp, f))
os.rmdir(tmp)
print("corpus written to", CORPUS)
