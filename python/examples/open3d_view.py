"""Decode a .pct file straight to an Open3D point cloud.

    python examples/open3d_view.py sweep.pct [out.ply]

Colours come from the file's colours when it has them, else from its intensities (a grey ramp).
Without out.ply it opens Open3D's viewer; with it, it writes the cloud there with Open3D.
"""

import sys

import numpy as np
import open3d as o3d

import pct


def to_open3d(cloud: dict) -> "o3d.geometry.PointCloud":
    """An o3d.geometry.PointCloud of a decoded cloud (pct.decode's dict). Open3D keeps its points
    in its own buffer: Vector3dVector copies the (N, 3) float64 array once."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud["xyz"]))
    if "colour" in cloud:
        pc.colors = o3d.utility.Vector3dVector(cloud["colour"] / 65535.0)
    elif "intensity" in cloud and len(cloud["intensity"]):
        i = cloud["intensity"].astype(np.float64)
        grey = (i - i.min()) / max(float(np.ptp(i)), 1e-12)
        pc.colors = o3d.utility.Vector3dVector(np.repeat(grey[:, None], 3, axis=1))
    return pc


def main() -> None:
    with open(sys.argv[1], "rb") as f:
        pc = to_open3d(pct.decode(f.read()))
    print(pc)
    if len(sys.argv) > 2:
        o3d.io.write_point_cloud(sys.argv[2], pc)
    else:
        o3d.visualization.draw_geometries([pc])


if __name__ == "__main__":
    main()
