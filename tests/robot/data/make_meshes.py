"""Regenerate the meshes of the three_link test robot (run from anywhere: writes next to this file).

link_1.obj: a cylinder (r 0.04, length 0.3) standing on the link origin;
link_2.stl: an off-centre box 0.03 x 0.05 x 0.25, which the URDF scales by (1, 2, 1).
"""

from pathlib import Path

import numpy as np
import open3d as o3d

MESHES = Path(__file__).resolve().parent / "three_link" / "meshes"


def main() -> None:
    MESHES.mkdir(parents=True, exist_ok=True)
    cylinder = o3d.geometry.TriangleMesh.create_cylinder(0.04, 0.3, resolution=24, split=1)
    cylinder.translate([0.0, 0.0, 0.15])
    o3d.io.write_triangle_mesh(str(MESHES / "link_1.obj"), cylinder, write_vertex_normals=False)
    box = o3d.geometry.TriangleMesh.create_box(0.03, 0.05, 0.25)
    box.translate([0.01, -0.025, 0.0])
    box.compute_triangle_normals()  # the STL writer needs face normals
    o3d.io.write_triangle_mesh(str(MESHES / "link_2.stl"), box)
    assert np.asarray(o3d.io.read_triangle_mesh(str(MESHES / "link_2.stl")).triangles).shape == (12, 3)


if __name__ == "__main__":
    main()
