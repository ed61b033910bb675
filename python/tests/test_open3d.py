"""The Open3D example (examples/open3d_view.py): a .pct decoded straight to an
o3d.geometry.PointCloud. Skipped where Open3D is not installed (it is not a test dependency:
its wheel is large and needs libusb-1.0 on Linux)."""

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest

import pct
from conftest import TESTDATA

o3d = pytest.importorskip("open3d")


def example():
    path = Path(__file__).resolve().parents[1] / "examples" / "open3d_view.py"
    spec = importlib.util.spec_from_file_location("open3d_view", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_decodes_straight_to_an_open3d_point_cloud(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pct.PctWarning)
        pct.encode_file(TESTDATA / "las" / "1.2-with-color.las", tmp_path / "a.pct")
    cloud = pct.decode((tmp_path / "a.pct").read_bytes())
    pc = example().to_open3d(cloud)
    assert isinstance(pc, o3d.geometry.PointCloud)
    assert np.array_equal(np.asarray(pc.points), cloud["xyz"])
    assert np.allclose(np.asarray(pc.colors), cloud["colour"] / 65535.0)
    assert o3d.io.write_point_cloud(str(tmp_path / "a.ply"), pc)
    assert len(o3d.io.read_point_cloud(str(tmp_path / "a.ply")).points) == 1065
